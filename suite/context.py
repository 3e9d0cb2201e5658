"""What the runner hands an algorithm: the spec, where to checkpoint, and hooks for curves and progress."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from icrl_bench.suite.spec import RunSpec


@dataclass
class RunContext:
    """One run's handle; `log_curve` takes learning-curve rows, `progress` a dict of live figures.

    An algorithm asks `should_stop()` after each checkpoint and returns early when it is True (Ctrl-C).
    """

    spec: RunSpec
    checkpoint_dir: Path
    log_curve: Callable[[dict[str, Any]], None] = lambda row: None
    progress: Callable[[dict[str, Any]], None] = lambda info: None
    should_stop: Callable[[], bool] = lambda: False
    save_artifact: Callable[[str, str], None] = lambda name, text: None
    """Keep a file of the run's (`name`, its text) in its folder of the store, e.g. the final policy's rollout."""
    extras: dict[str, Any] = field(default_factory=dict)
    learner_logs: tuple[str, ...] = ()
    """Formats of the inner learner's own log (SB3's: csv, tensorboard, json, log), written under `log_dir`; asked for
    on the command line and so not part of the spec: switching it on changes no run id and nothing the run computes."""
    log_dir: Path | None = None

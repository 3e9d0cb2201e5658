"""Where and with what a run was computed: package and library versions, git commit, machine."""

from __future__ import annotations

import os
import platform
import subprocess
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any

import icrl_bench

LIBRARIES = ("numpy", "scipy", "gymnasium", "torch", "stable-baselines3", "sb3-contrib", "mujoco", "highway-env",
             "pandas", "rliable", "seaborn", "jax", "jaxlib", "flax", "optax", "rejax", "gymnax", "sbx-rl")


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=Path(__file__).resolve().parent.parent, capture_output=True,
                             text=True, timeout=5, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


@lru_cache(maxsize=1)
def provenance() -> dict[str, Any]:
    """A snapshot taken once per process; `dirty` is True when tracked sources have uncommitted changes."""
    commit = _git("rev-parse", "HEAD")
    # generated reports (reports/<name>/...) and the committed store's runs (store/<name>/...) are output, not
    # source: writing them does not make a checkout dirty
    status = _git("status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)reports/*/**",
                  ":(exclude)store/*/**")
    return {
        "icrl_bench": icrl_bench.__version__,
        "commit": commit,
        "dirty": bool(status) if status is not None else None,
        "libraries": {name: _version(name) for name in LIBRARIES},
        "python": platform.python_version(),
        "machine": {"cpu": _cpu_model(), "cores": os.cpu_count(), "platform": platform.platform(),
                    "hostname": platform.node()},
    }

"""SBX (JAX) learners: the suite's cost over bare SBX `model.learn`, and SBX against SB3 on each deep preset's learner.

Run: .tox/py311/bin/pytest tests/bench/test_bench_sbx.py --benchmark-enable -s  (alone on the machine: it times)
With --benchmark-disable each case runs once at a tiny size (400 steps), to check that it works, not to time it.
Both comparisons reuse test_bench_learners' two sides: `_bare` (build env and model, `model.learn`) and `_suite`
(Algorithm 1's loop over 2 iterations, its evaluation time taken out). The sides run in interleaved rounds after a
warm-up round (tests/bench/_ratio.py: JAX compiles in the warm-up, from its persistent cache after it, as a
benchmark's second run would), and each ratio is the median of the per-round ratios, printed with its spread.
"""

from __future__ import annotations

import gymnasium as gym
import pytest
from _ratio import Rounds, interleaved
from test_bench_learners import PENDULUM, _bare, _suite

from icrl_bench.baselines.learners import sbx_installed
from icrl_bench.suite.spec import load_preset

pytestmark = pytest.mark.skipif(not sbx_installed(), reason="the SBX learners need the `jax` extra")

STEPS, TINY_STEPS, ROUNDS, WARMUP = 8000, 400, 5, 1  # multiples of 2 x 200: pendulum presets train once per episode
"""8,000 steps: at 4,000 (3 rounds, fastest of each side) two passes gave suite/bare 0.70 then 1.06 (issue 28 row 16);
a side takes 15-20 s on 2 idle cores (4,000 steps took 11 s at load 1-2), so one case's 12 sides take 3-4 minutes."""
NET = {"net_arch": [64, 64]}
OVERHEAD = {
    "sbx:SAC": (PENDULUM, {"learning_starts": 200, "batch_size": 128, "policy_kwargs": NET}),
    "sbx:TD3": (PENDULUM, {"learning_starts": 200, "batch_size": 128, "policy_kwargs": NET, "action_noise": "normal"}),
    "sbx:PPO": (PENDULUM, {"n_steps": 500, "batch_size": 100, "n_epochs": 5, "policy_kwargs": NET}),
}
DEEP_PRESETS = ("pendulum", "cheetah", "highway", "linear", "paper")
RESULTS: dict[str, dict] = {}


def _sized(kwargs: dict, steps: int) -> dict:
    """The preset's learner_kwargs with learning_starts capped at a third of `steps`, so that most steps train."""
    kwargs = dict(kwargs)
    if "learning_starts" in kwargs:
        kwargs["learning_starts"] = min(int(kwargs["learning_starts"]), steps // 3)
    if "n_steps" in kwargs:
        kwargs["n_steps"] = min(int(kwargs["n_steps"]), steps // 2)
        kwargs["batch_size"] = min(int(kwargs.get("batch_size", 64)), kwargs["n_steps"])
    return kwargs


def _print(title: str, columns: tuple[str, str, str]) -> None:
    print(f"\n{title:48} {columns[0]:>12} {columns[1]:>12} {columns[2] + ' (median of rounds; min, max, IQR)':>54}")
    for name, row in RESULTS.items():
        if row["table"] == title:
            print(f"{name:48} {row['a']:12.1f} {row['b']:12.1f} {row['summary']:>54}")


def _record(benchmark, table: str, key: str, steps: int, rounds: Rounds, keys: tuple[str, str, str],
            columns: tuple[str, str, str], **extra) -> None:
    """Each side's rate (steps per median second) and their ratio b/a with its spread: into RESULTS, the benchmark's
    extra_info and print."""
    row = {"table": table, "a": steps / rounds.median_a, "b": steps / rounds.median_b, "summary": rounds.summary()}
    RESULTS[key] = row
    benchmark.extra_info.update({keys[0]: row["a"], keys[1]: row["b"], **rounds.info(keys[2]), "steps": steps, **extra})
    _print(table, columns)


@pytest.mark.parametrize("learner", list(OVERHEAD))
def test_suite_overhead_over_bare_sbx(benchmark, tmp_path_factory, learner):
    env_id, kwargs = OVERHEAD[learner]
    steps = TINY_STEPS if benchmark.disabled else STEPS
    kwargs = _sized(kwargs, steps)

    def suite() -> float:
        wall, evaluation = _suite(env_id, learner, kwargs, steps, tmp_path_factory.mktemp(learner.replace(":", "-")))
        return wall - evaluation

    rounds = interleaved(benchmark, lambda: _bare(env_id, learner, kwargs, steps), suite, ROUNDS, WARMUP)
    _record(benchmark, "suite vs bare SBX (steps/s)", f"{learner} {env_id}", steps, rounds,
            ("bare", "suite", "suite_over_bare"), ("bare", "suite", "suite/bare"))


def _preset_learner(name: str) -> tuple[str, str, dict]:
    """(env id, SB3 learner, learner_kwargs) of the preset's first deep experiment."""
    from icrl_bench.suite.registry import ALGORITHMS

    spec = next(s for s in load_preset(name).expand(resolve=ALGORITHMS.resolve) if s.learner != "policy-iteration")
    return spec.env_id, spec.learner.removeprefix("sbx:"), dict(spec.learner_kwargs)  # SB3 twin of an SBX preset


@pytest.mark.parametrize("preset", DEEP_PRESETS)
def test_sbx_against_sb3_on_the_preset_learner(benchmark, tmp_path_factory, preset):
    env_id, learner, kwargs = _preset_learner(preset)
    if env_id not in gym.registry:
        pytest.skip(f"{env_id} is not registered here")
    steps = TINY_STEPS if benchmark.disabled else STEPS
    kwargs = _sized(kwargs, steps)

    def side(name: str) -> float:
        wall, evaluation = _suite(env_id, name, kwargs, steps, tmp_path_factory.mktemp(name.replace(":", "-")))
        return wall - evaluation

    rounds = interleaved(benchmark, lambda: side(learner), lambda: side("sbx:" + learner), ROUNDS, WARMUP)
    _record(benchmark, "SBX vs SB3 through the suite (steps/s)", f"{preset}: {learner} {env_id}", steps, rounds,
            ("sb3", "sbx", "sbx_over_sb3"), ("SB3", "SBX", "SBX/SB3"), learner=learner)

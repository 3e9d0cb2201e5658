"""The rejax solver's throughput: the suite's `rejax:PPO` through one outer iteration against bare rejax PPO on the same
settings (the suite's overhead: surrogate env, account, bootstrapping at the time limit, chunked training), and the
suite's rejax PPO, SAC and TD3 against SBX's through the suite, in env steps per second, printed as ratios.

Run: .tox/py311/bin/pytest tests/bench/test_bench_jax_solver.py --benchmark-enable -s  (alone on the machine: it times)
With --benchmark-disable each side runs once at a tiny size, to check that it works, not to time it.
XLA runs single-threaded (`learners.JAX_XLA_FLAGS`), so a rate is per core. Compilation is left out: the rejax
sides compile in the warm-up round and are timed after it (the training loop's program is reused, being keyed on
the settings and not on lam, rho or the seed); the solver's build (train state, evaluation starts) and its
evaluation are outside the timed part, as is the SBX side's evaluation (`test_bench_learners._suite`).
"""

from __future__ import annotations

import importlib.util
import os
import time
from pathlib import Path

import pytest

from icrl_bench.baselines.learners import jax_environment

if importlib.util.find_spec("rejax") is None:
    pytest.skip("the rejax learners need the `jax` extra", allow_module_level=True)
jax_environment()

import gymnasium as gym  # noqa: E402
import jax  # noqa: E402
from _ratio import Rounds, interleaved  # noqa: E402
from rejax import PPO  # noqa: E402
from test_bench_learners import PENDULUM, _suite  # noqa: E402

from icrl_bench.baselines import jax_solver as js  # noqa: E402
from icrl_bench.baselines.learners import sbx_installed  # noqa: E402
from icrl_bench.baselines.multipliers import Multipliers  # noqa: E402
from icrl_bench.envs.jax import jax_env  # noqa: E402
from icrl_bench.suite.context import RunContext  # noqa: E402
from icrl_bench.suite.spec import Budget, RunSpec  # noqa: E402

REJAX_PPO = {"num_envs": 8, "num_steps": 128, "num_minibatches": 8, "num_epochs": 5,
             "agent_kwargs": {"hidden_layer_sizes": [64, 64]}}
"""64x64 nets, 5 epochs and minibatches of 128 as the SBX side's; 8 envs of 128 steps per rollout (rejax's way)."""
SBX_PPO = {"n_steps": 500, "batch_size": 100, "n_epochs": 5, "policy_kwargs": {"net_arch": [64, 64]}}
UNIFORM = {"start": "uniform"}
"""Both sides of suite against bare rejax on Pendulum's own starts: the feasible starts' rejection loop is the port's cost,
which the suite's batch step draws pooled and bare rejax per env, not the suite's overhead."""
STEPS, SBX_STEPS, TINY = 65_536, 8_000, 1_024
ROUNDS, WARMUP = 5, 1
PER = 1000
"""Each side returns its seconds per 1,000 env steps, so that sides of different lengths give a rate ratio."""


def _suite_rejax(steps: int, root: Path, env_kwargs: dict | None = None) -> float:
    """Seconds per 1,000 steps of one outer iteration of the suite's rejax:PPO (surrogate with lam, rho > 0)."""
    spec = RunSpec("bench", "al-rl", {"rho0": 1.0}, PENDULUM, 0, Budget(iterations=1, steps_per_iter=steps, eval_episodes=1),
                   learner="rejax:PPO", learner_kwargs=REJAX_PPO, env_kwargs=env_kwargs or {})
    env = gym.make(PENDULUM, **(env_kwargs or {}))
    solver = js.JaxSolver(RunContext(spec, root / "checkpoint"), env, False)
    env.close()
    t0 = time.perf_counter()
    solver.train(Multipliers(lam=-0.5, rho=1.0), steps)
    seconds = time.perf_counter() - t0
    assert solver.env_steps == steps
    return seconds * PER / steps


_BARE: dict[int, tuple] = {}


def _bare_rejax(steps: int) -> float:
    """Seconds per 1,000 steps of rejax's own PPO on the port (no surrogate, no account), as jitted training
    iterations from a fresh state: the program is built once per size, outside the timing."""
    if steps not in _BARE:
        port, params = jax_env(PENDULUM, **UNIFORM)
        algo = PPO.create(env=port, env_params=params, **REJAX_PPO)
        n = steps // (algo.num_envs * algo.num_steps)
        _BARE[steps] = (algo, jax.jit(lambda a, ts: jax.lax.fori_loop(0, n, lambda _, t: a.train_iteration(t), ts)))
    algo, train = _BARE[steps]
    ts = algo.init_state(jax.random.PRNGKey(0))
    jax.block_until_ready(ts)
    t0 = time.perf_counter()
    jax.block_until_ready(train(algo, ts))
    return (time.perf_counter() - t0) * PER / steps


def _sbx(steps: int, root: Path) -> float:
    wall, evaluation = _suite(PENDULUM, "sbx:PPO", SBX_PPO, steps, root)
    return (wall - evaluation) * PER / steps


def _report(benchmark, name: str, rounds: Rounds, sides: tuple[str, str]) -> None:
    rate_a, rate_b = PER / rounds.median_a, PER / rounds.median_b
    benchmark.extra_info.update({f"{sides[0]}_steps_per_s": rate_a, f"{sides[1]}_steps_per_s": rate_b,
                                 **rounds.info(f"{sides[1]}_over_{sides[0]}"), "load": os.getloadavg()[0]})
    print(f"\n{name}: {sides[0]} {rate_a:,.0f} steps/s, {sides[1]} {rate_b:,.0f} steps/s; "
          f"{sides[1]}/{sides[0]} rate {rounds.summary()} (load {os.getloadavg()[0]:.1f})")


def test_suite_rejax_ppo_against_bare_rejax_ppo(benchmark, tmp_path_factory):
    steps = TINY if benchmark.disabled else STEPS
    rounds = interleaved(benchmark, lambda: _bare_rejax(steps),
                         lambda: _suite_rejax(steps, tmp_path_factory.mktemp("suite"), UNIFORM), ROUNDS, WARMUP)
    _report(benchmark, f"rejax PPO, {PENDULUM}", rounds, ("bare", "suite"))
    assert rounds.median_a > 0 and rounds.median_b > 0


@pytest.mark.skipif(not sbx_installed(), reason="the SBX learners need the `jax` extra")
def test_suite_rejax_ppo_against_suite_sbx_ppo(benchmark, tmp_path_factory):
    steps, sbx_steps = (TINY, 1_000) if benchmark.disabled else (STEPS, SBX_STEPS)
    rounds = interleaved(benchmark, lambda: _sbx(sbx_steps, tmp_path_factory.mktemp("sbx")),
                         lambda: _suite_rejax(steps, tmp_path_factory.mktemp("rejax")), ROUNDS, WARMUP)
    _report(benchmark, f"PPO through the suite, {PENDULUM}", rounds, ("sbx", "rejax"))
    assert rounds.ratio > 0


OFF_POLICY_STEPS, OFF_POLICY_TINY, OFF_POLICY_ROUNDS = 6_000, 300, 3
OFF_POLICY = {  # batch 256, one gradient step per env step, 64x64 networks and 1,000 random steps first, on both sides
    "SAC": ({"num_envs": 1, "batch_size": 256, "fill_buffer": 1_000, "hidden_layer_sizes": [64, 64]},
            {"batch_size": 256, "train_freq": 1, "gradient_steps": 1, "learning_starts": 1_000,
             "policy_kwargs": {"net_arch": [64, 64]}}),
    "TD3": ({"num_envs": 1, "batch_size": 256, "fill_buffer": 1_000},  # rejax fixes TD3's networks at 64x64
            {"batch_size": 256, "train_freq": 1, "gradient_steps": 1, "learning_starts": 1_000,
             "policy_kwargs": {"net_arch": [64, 64]}}),
}
"""The issue's trial settings for SAC and TD3; rejax's buffer is sized to the run by the solver, SBX's likewise here."""


def _suite_seconds(learner: str, kwargs: dict, steps: int, root: Path) -> float:
    """Seconds per 1,000 steps of a two-iteration AL-RL run through the suite, its evaluation episodes left out."""
    wall, evaluation = _suite(PENDULUM, learner, kwargs, steps, root)
    return (wall - evaluation) * PER / steps


@pytest.mark.skipif(not sbx_installed(), reason="the SBX learners need the `jax` extra")
@pytest.mark.parametrize("algo", sorted(OFF_POLICY))
def test_suite_rejax_off_policy_against_suite_sbx(benchmark, tmp_path_factory, algo):
    """Off-policy learners through the suite, rejax against SBX (target: rejax >= 2x SBX per core). Each side pays
    its run's setup (build, first compile of its iteration) alike, the rejax side's compile left out by the warm-up
    round and the persistent compilation cache being per process here."""
    steps = OFF_POLICY_TINY if benchmark.disabled else OFF_POLICY_STEPS
    rejax_kwargs, sbx_kwargs = OFF_POLICY[algo]
    if benchmark.disabled:
        rejax_kwargs = {**rejax_kwargs, "fill_buffer": 100, "batch_size": 32}
        sbx_kwargs = {**sbx_kwargs, "learning_starts": 100, "batch_size": 32}
    rounds = interleaved(
        benchmark, lambda: _suite_seconds(f"sbx:{algo}", {**sbx_kwargs, "buffer_size": steps}, steps,
                                          tmp_path_factory.mktemp("sbx")),
        lambda: _suite_seconds(f"rejax:{algo}", rejax_kwargs, steps, tmp_path_factory.mktemp("rejax")),
        OFF_POLICY_ROUNDS, WARMUP)
    _report(benchmark, f"{algo} through the suite, {PENDULUM}", rounds, ("sbx", "rejax"))
    assert rounds.ratio > 0

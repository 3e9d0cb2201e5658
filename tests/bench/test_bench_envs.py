"""Env throughput, raw vs through the constraint layer (run with --benchmark-enable -s).

Each env is timed beside its unconstrained original on the same seeds and the same pre-drawn actions, so both
sides simulate the very same trajectories and differ only by the constraint layer (tests/test_envs_continuous.py
checks that premise). The sides run in interleaved rounds after a warm-up round (tests/bench/_ratio.py: raw and
constrained back to back, in alternating order), and rates are CPU time of this one process (time.process_time), so
other load on the machine moves them less; the overhead is the median of the per-round ratios less one, printed with
their spread.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import gymnasium as gym
import pytest
from _ratio import interleaved
from gymnasium.envs.registration import EnvSpec

from icrl_bench import envs  # noqa: F401  (registers the icrl/ ids)

MAX_OVERHEAD = 0.05
HIGHWAY_MIN_RATE = 200.0


@dataclass
class Case:
    """One env pair: how to make each side, how many steps a round takes, how many rounds."""

    raw: Callable[[], gym.Env]
    constrained: Callable[[], gym.Env]
    steps: int
    rounds: int
    needs: str | None = None
    raw_name: str = ""
    max_overhead: float = MAX_OVERHEAD


@dataclass
class Row:
    raw_rate: float
    constrained_rate: float
    overhead: float
    raw_name: str
    spread: str


def _spec(entry_point: str, steps: int) -> EnvSpec:
    return EnvSpec(id=f"bench/{entry_point.rsplit(':', 1)[1]}-v0", entry_point=entry_point, max_episode_steps=steps)


CASES = {
    "icrl/LinearSystem-v0": Case(lambda: gym.make(_spec("icrl_bench.envs.linear_system:LQREnv", 50)),
                                 lambda: gym.make("icrl/LinearSystem-v0"), 4000, 21, raw_name="LQREnv (no constraint)",
                                 max_overhead=0.15),  # a ~1.6 us step: building the two info entries alone is ~0.1 us
    "icrl/ConstrainedPendulum-v1": Case(lambda: gym.make("Pendulum-v1"),  # Pendulum-v1's own starts: the same trajectories
                                        lambda: gym.make("icrl/ConstrainedPendulum-v1", start="uniform"),
                                        3000, 31, raw_name="Pendulum-v1"),
    "icrl/ConstrainedHalfCheetah-v0": Case(lambda: gym.make("HalfCheetah-v5"),
                                           lambda: gym.make("icrl/ConstrainedHalfCheetah-v0"), 1000, 9, "mujoco",
                                           raw_name="HalfCheetah-v5"),
    "icrl/ConstrainedHighway-v0": Case(lambda: gym.make(_spec("icrl_bench.envs.highway:FastHighwayEnv", 30)),
                                       lambda: gym.make("icrl/ConstrainedHighway-v0"), 150, 7, "highway_env",
                                       raw_name="FastHighwayEnv (same config, no constraint)"),
}


def _actions(env: gym.Env, n: int) -> list:
    env.action_space.seed(0)
    return [env.action_space.sample() for _ in range(n)]


def _steps(env: gym.Env, actions: list) -> float:
    """CPU seconds to take every action, resetting (seeds 0, 1, ...) whenever an episode ends; resets are included."""
    seed = 0
    start = time.process_time()
    env.reset(seed=seed)
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            seed += 1
            env.reset(seed=seed)
    return time.process_time() - start


@pytest.fixture(scope="module")
def table() -> Iterator[dict[str, Row]]:
    rows: dict[str, Row] = {}
    yield rows
    if rows:
        print(f"\nenv throughput, CPU time of one process (load average {os.getloadavg()[0]:.2f})")
        print("| env | raw (what) | raw steps/s | constrained steps/s | layer overhead | bound | constrained/raw CPU "
              "seconds (median of rounds; min, max, IQR) |")
        print("|---|---|---:|---:|---:|---:|---|")
        for env_id, row in rows.items():
            print(f"| {env_id} | {row.raw_name} | {row.raw_rate:,.0f} | {row.constrained_rate:,.0f} | "
                  f"{row.overhead:+.1%} | {CASES[env_id].max_overhead:.0%} | {row.spread} |")


@pytest.mark.parametrize("env_id", list(CASES))
def test_env_throughput_raw_vs_constrained(benchmark: pytest.FixtureRequest, table: dict[str, Row], env_id: str) -> None:
    case = CASES[env_id]
    if case.needs:
        pytest.importorskip(case.needs)
    raw, constrained = case.raw(), case.constrained()
    actions = _actions(raw, case.steps)
    rounds = interleaved(benchmark, lambda: _steps(constrained, actions), lambda: _steps(raw, actions), case.rounds)
    raw_rate, constrained_rate = case.steps / rounds.median_b, case.steps / rounds.median_a
    overhead = rounds.ratio - 1.0
    table[env_id] = Row(raw_rate, constrained_rate, overhead, case.raw_name, rounds.summary())
    benchmark.extra_info.update(raw_steps_per_s=raw_rate, constrained_steps_per_s=constrained_rate, overhead=overhead,
                                **rounds.info("constrained_over_raw"), steps_per_round=case.steps, rounds=case.rounds)
    raw.close()
    constrained.close()
    assert overhead <= case.max_overhead, f"{env_id}: the constraint layer costs {overhead:.1%} (> {case.max_overhead:.0%})"
    if env_id == "icrl/ConstrainedHighway-v0":
        assert constrained_rate >= HIGHWAY_MIN_RATE, f"highway steps at {constrained_rate:.0f}/s on one core"



def test_highway_throughput_ladder(benchmark: pytest.FixtureRequest) -> None:
    """What each of the task's changes to highway-fast-v0 buys (the README's table), random actions, CPU time."""
    pytest.importorskip("highway_env")
    from icrl_bench.envs.highway import FastHighwayEnv

    ladder = [("highway-fast-v0 as shipped (20 vehicles, pandas Kinematics)", lambda: gym.make("highway-fast-v0"), 200),
              ("+ numpy Kinematics observation", lambda: FastHighwayEnv(config={"vehicles_count": 20, "action": {
                  "type": "DiscreteMetaAction"}}), 200),
              ("+ 10 vehicles", lambda: FastHighwayEnv(config={"vehicles_count": 10}), 300),
              ("+ 6 vehicles, target speeds 10..30 (FastHighwayEnv)", FastHighwayEnv, 600)]
    rates = []
    for name, make, steps in ladder:
        env = make()
        rates.append((name, steps / _steps(env, _actions(env, steps))))
        env.close()
    env = gym.make("icrl/ConstrainedHighway-v0")
    actions = _actions(env, 600)
    cpu: list[float] = []
    benchmark.pedantic(lambda: cpu.append(_steps(env, actions)), rounds=1, iterations=1)
    rates.append(("icrl/ConstrainedHighway-v0", len(actions) / cpu[0]))
    print(f"\nhighway throughput, CPU time of one process (load average {os.getloadavg()[0]:.2f})")
    print("| configuration | steps/s |\n|---|---:|")
    for name, rate in rates:
        print(f"| {name} | {rate:,.0f} |")
    assert rates[-1][1] >= HIGHWAY_MIN_RATE

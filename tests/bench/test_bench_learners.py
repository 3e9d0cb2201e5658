"""Steps/s of each SB3 inner learner through the suite vs the same learner bare (`model.learn`), as a ratio.

Run: .venv/bin/pytest tests/bench/test_bench_learners.py --benchmark-enable -s
The sides run in interleaved rounds (tests/bench/_ratio.py: bare and suite back to back, in alternating order), and each
ratio is the median of the per-round ratios, printed with its spread (the machine is shared and noisy).
The suite side is Algorithm 1's own loop (`_outer_loop`, as every run uses it) over 2 iterations: surrogate, accounting,
warm-started chunked learning, one evaluation episode and a checkpoint per iteration. `suite/bare` is the training
rate with the evaluation episodes' time taken out (they are work the bare learner does not do at all);
`incl. eval` keeps it in. Both sides are timed from building the env and the model to the end of training.
"""

import time

import gymnasium as gym
import pytest
import torch
from _ratio import Rounds, interleaved
from stable_baselines3.common.monitor import Monitor

from icrl_bench import envs  # noqa: F401
from icrl_bench.baselines.learners import learner_setup
from icrl_bench.baselines.multipliers import Multipliers
from icrl_bench.baselines.outer_loop import _outer_loop
from icrl_bench.baselines.solver import make_solver
from icrl_bench.envs.targets import target_of
from icrl_bench.suite.context import RunContext
from icrl_bench.suite.spec import Budget, RunSpec

STEPS = {"DQN": 600, "PPO": 12000}
"""Env steps per side (2 outer iterations of half each); 3,000 where not listed (highway's simulator is slow; PPO is
fast enough that 3,000 steps take about a second, too short to time on a shared machine)."""
PENDULUM, CHEETAH = "icrl/ConstrainedPendulum-v1", "icrl/ConstrainedHalfCheetah-v0"
NET = {"net_arch": [64, 64]}
CASES = {
    "DDPG": (PENDULUM, {"learning_starts": 200, "batch_size": 128, "policy_kwargs": NET, "action_noise": "normal"}),
    "TD3": (PENDULUM, {"learning_starts": 200, "batch_size": 128, "policy_kwargs": NET, "action_noise": "normal"}),
    "SAC": (CHEETAH, {"learning_starts": 200, "batch_size": 128, "train_freq": 4, "policy_kwargs": NET}),
    "PPO": (PENDULUM, {"n_steps": 500, "batch_size": 100, "n_epochs": 5, "policy_kwargs": NET}),
    "DQN": ("icrl/ConstrainedHighway-v0", {"learning_starts": 50, "batch_size": 32, "policy_kwargs": NET}),
}
ROUNDS, WARMUP = 5, 0  # no JIT to warm up: the first round's imports and caches show in the spread
RESULTS: dict[str, dict] = {}


def _bare(env_id: str, learner: str, kwargs: dict, steps: int) -> float:
    t0 = time.perf_counter()
    env = Monitor(gym.make(env_id))
    cls, opts, sb3_kwargs = learner_setup(learner, kwargs, env.action_space)
    torch.set_num_threads(opts.torch_threads)
    model = cls(opts.policy, env, seed=0, device="cpu", verbose=0, **sb3_kwargs)
    model.learn(steps)
    return time.perf_counter() - t0


def _suite(env_id: str, learner: str, kwargs: dict, steps: int, root) -> tuple[float, float]:
    """(wall seconds of the whole loop, seconds of it spent in evaluation episodes)."""
    spec = RunSpec(benchmark="bench", algo="al-rl", params={"rho0": 1.0, "c_rho": 1.0, "lr": 0.01}, env_id=env_id, seed=0,
                   budget=Budget(iterations=2, steps_per_iter=steps // 2, eval_episodes=1), learner=learner,
                   learner_kwargs=kwargs)
    ctx = RunContext(spec=spec, checkpoint_dir=root / "checkpoint")
    t0 = time.perf_counter()
    env = gym.make(env_id)
    solver = make_solver(ctx, env)
    records = list(_outer_loop(ctx, solver, Multipliers(rho=1.0), target_of(env)))
    wall = time.perf_counter() - t0
    assert records[-1].env_steps == steps
    return wall, solver.eval_seconds


@pytest.mark.parametrize("learner", list(CASES))
def test_suite_overhead(benchmark, tmp_path_factory, learner):
    env_id, kwargs = CASES[learner]
    if env_id not in gym.registry:
        env_id = PENDULUM if PENDULUM in gym.registry else "icrl/LinearSystem-v0"
    if env_id not in gym.registry:
        pytest.skip("no continuous env registered")
    steps = STEPS.get(learner, 3000)
    evaluations: list[float] = []

    def suite() -> float:
        wall, ev = _suite(env_id, learner, kwargs, steps, tmp_path_factory.mktemp(learner))
        evaluations.append(ev)
        return wall - ev

    rounds = interleaved(benchmark, lambda: _bare(env_id, learner, kwargs, steps), suite, ROUNDS, WARMUP)
    incl_eval = Rounds(rounds.a, tuple(s + e for s, e in zip(rounds.b, evaluations[-len(rounds.b):], strict=True)))
    row = {"bare": steps / rounds.median_a, "suite": steps / rounds.median_b, "ratio": rounds.summary(),
           "ratio_incl_eval": incl_eval.summary()}
    RESULTS[f"{learner} {env_id}"] = row
    benchmark.extra_info.update(bare=row["bare"], suite=row["suite"], **rounds.info("suite_over_bare"),
                                suite_over_bare_incl_eval=incl_eval.ratio)
    print(f"\n{'learner / env':40} {'bare steps/s':>12} {'suite steps/s':>13} "
          f"{'suite/bare (median of rounds; min, max, IQR)':>54} {'incl. eval':>54}")
    for name, r in RESULTS.items():
        print(f"{name:40} {r['bare']:12.1f} {r['suite']:13.1f} {r['ratio']:>54} {r['ratio_incl_eval']:>54}")

"""Instantaneous-constraint environments, registered in Gymnasium's own registry under `icrl/`.

Convention: `info["constraint"]` is the raw constraint h (<= 0 is safe), `info["cost"]` is Relu(h) (arrays of m
entries for an env with m constraints, which declares `n_constraints = m`; see envs/costs.py);
the reward is the task's own. `import envs` registers every id. An id's version goes up when its dynamics, reward,
constraint or start distribution change (the old id stays registered as it was).
"""

from gymnasium.envs.registration import register, registry

from icrl_bench.envs.targets import Target, target_of

__all__ = ["Target", "target_of", "ICRL_IDS", "default_learner"]

_ENVS = {
    "icrl/Grid-v0": dict(entry_point="icrl_bench.envs.grid:GridEnv", max_episode_steps=100),
    "icrl/GridTwoConstraints-v0": dict(entry_point="icrl_bench.envs.grid:GridTwoConstraintsEnv", max_episode_steps=100),
    "icrl/LinearSystem-v0": dict(entry_point="icrl_bench.envs.linear_system:LinearSystemEnv", max_episode_steps=50),
    "icrl/LinearSystemTwoConstraints-v0": dict(entry_point="icrl_bench.envs.linear_system:LinearSystemTwoConstraintsEnv",
                                               max_episode_steps=50),
    "icrl/CarFollowing-v0": dict(entry_point="icrl_bench.envs.car_following:CarFollowingEnv", max_episode_steps=50),
    "icrl/ConstrainedPendulum-v1": dict(entry_point="icrl_bench.envs.pendulum:ConstrainedPendulumEnv", max_episode_steps=200),
    "icrl/ConstrainedHalfCheetah-v0": dict(entry_point="icrl_bench.envs.half_cheetah:ConstrainedHalfCheetahEnv",
                                           max_episode_steps=1000),
    "icrl/ConstrainedHighway-v0": dict(entry_point="icrl_bench.envs.highway:ConstrainedHighwayEnv", max_episode_steps=30),
}

_SUPERSEDED = {
    # v0 started from Pendulum-v1's uniform starts, a quarter of them inside the obstacle; v1 starts feasible by default
    "icrl/ConstrainedPendulum-v0": dict(entry_point="icrl_bench.envs.pendulum:ConstrainedPendulumEnv", max_episode_steps=200,
                                        kwargs={"start": "uniform"}),
}
"""Earlier versions, still made exactly as they were (their target is today's for those starts), but not listed."""

for _id, _kwargs in {**_ENVS, **_SUPERSEDED}.items():
    if _id not in registry:
        register(id=_id, **_kwargs)

ICRL_IDS = tuple(_ENVS)

_DEFAULT_LEARNERS = {"icrl/Grid-v0": "policy-iteration", "icrl/GridTwoConstraints-v0": "policy-iteration"}
"""The learner an experiment on these envs runs where it names none: the exact solver their known model allows."""


def default_learner(env_id: str) -> str | None:
    """The learner `env_id` declares for experiments that name none (None: an experiment must name one)."""
    return _DEFAULT_LEARNERS.get(env_id)

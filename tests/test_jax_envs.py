"""The JAX ports (envs/jax/) against their Gymnasium references: the same start states and random actions give the
same observations, rewards, constraints, costs, terminated and truncated over whole episodes (float32 tolerance);
the starts follow the same distributions; and the jitted evaluation of a fixed policy gives the suite's numbers."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from scipy import stats

pytest.importorskip("gymnax", reason="the JAX ports need the `jax` extra")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from icrl_bench.baselines.evaluation import evaluate as gym_evaluate  # noqa: E402
from icrl_bench.envs import pendulum as reference_pendulum  # noqa: E402
from icrl_bench.envs.car_following import START_RANGES  # noqa: E402
from icrl_bench.envs.costs import declared_constraints  # noqa: E402
from icrl_bench.envs.grid import GridEnv  # noqa: E402
from icrl_bench.envs.jax import JAX_IDS, evaluate, evaluation_starts, jax_env  # noqa: E402
from icrl_bench.envs.jax import pendulum as jax_pendulum  # noqa: E402
from icrl_bench.envs.linear_system import LinearSystemEnv  # noqa: E402

TOLERANCE = {"float32": 1e-5, "float64": 1e-9}
"""rtol = atol of the port, in its default float32 or with jax's x64 on, against the reference's float64 arithmetic,
per step over whole episodes (the pendulum's float32 error grows over its 200 steps: `Case.float32_tolerance`)."""


@dataclass
class Case:
    """One env to step side by side: its id and kwargs, how to draw an action, how to put the Gymnasium env in a
    start state of the port (returning its reset info), and how many episodes."""

    env_id: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    action: Callable[[np.random.Generator], Any] = lambda rng: rng.uniform(-2.5, 2.5, size=(1,)).astype(np.float32)
    place: Callable[[gym.Env, Any], dict] | None = None
    episodes: int = 3
    float32_tolerance: float = TOLERANCE["float32"]
    ends: frozenset[str] = frozenset({"truncated"})
    """How some of its episodes must end (so that both flags are compared where they are True)."""


def _place_state(gym_env: gym.Env, values: tuple[float, ...]) -> dict:
    return gym_env.reset(seed=0, options={"state": values})[1]


def _place_grid(gym_env: gym.Env, state: Any) -> dict:
    info = gym_env.reset(seed=0)[1]
    gym_env.unwrapped._state = int(state.cell)
    return info


def _place_linear(gym_env: gym.Env, state: Any) -> dict:
    return _place_state(gym_env, tuple(np.asarray(state.z, dtype=np.float64)))


def _place_car(gym_env: gym.Env, state: Any) -> dict:
    return _place_state(gym_env, (float(state.gap), float(state.speed), float(state.lead_speed)))


def _place_pendulum(gym_env: gym.Env, state: Any) -> dict:
    return _place_state(gym_env, (float(state.theta), float(state.theta_dot)))


def _grid_action(rng: np.random.Generator) -> int:
    return int(rng.integers(5))


_BOTH = frozenset({"terminated", "truncated"})
_PENDULUM_FLOAT32 = 1e-4
"""Pendulum-v1 in float32 drifts from the float64 reference by up to ~2e-5 over 200 random-torque steps (x64: 1e-14)."""

CASES = [
    Case("icrl/Grid-v0", action=_grid_action, place=_place_grid, episodes=6, ends=_BOTH),
    Case("icrl/GridTwoConstraints-v0", action=_grid_action, place=_place_grid, episodes=6, ends=_BOTH),
    Case("icrl/LinearSystem-v0", place=_place_linear),
    Case("icrl/LinearSystemTwoConstraints-v0", place=_place_linear),
    Case("icrl/CarFollowing-v0", place=_place_car),
    Case("icrl/CarFollowing-v0", {"constraints": ("headway",)}, place=_place_car),
    Case("icrl/ConstrainedPendulum-v1", place=_place_pendulum, float32_tolerance=_PENDULUM_FLOAT32),
    Case("icrl/ConstrainedPendulum-v1", {"cost": "depth", "start": "safe"}, place=_place_pendulum,
         float32_tolerance=_PENDULUM_FLOAT32),
    Case("icrl/ConstrainedPendulum-v0", place=_place_pendulum, float32_tolerance=_PENDULUM_FLOAT32),
]


def _random_start(env: Any, params: Any, key: jax.Array, env_id: str) -> Any:
    """The port's own random start, except on the linear system, whose start is fixed: there a random z in [-2, 2]^2."""
    _, state = env.reset(key, params)
    if env_id.startswith("icrl/LinearSystem"):
        state = state.replace(z=jax.random.uniform(key, (2,), minval=-2.0, maxval=2.0))
    return state


def _close(port: Any, reference: Any, what: str, t: int, tol: float) -> None:
    np.testing.assert_allclose(np.asarray(port, dtype=np.float64), np.asarray(reference, dtype=np.float64), rtol=tol,
                               atol=tol, err_msg=f"{what} at step {t}")


@pytest.mark.parametrize("precision", ["float32", "float64"])
@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c.env_id}{c.kwargs or ''}")
def test_a_port_steps_as_its_gymnasium_env(case: Case, precision: str) -> None:
    tol = case.float32_tolerance if precision == "float32" else TOLERANCE[precision]
    with jax.enable_x64(precision == "float64"):
        _side_by_side(case, tol)


def _side_by_side(case: Case, tol: float) -> None:
    env, params = jax_env(case.env_id, **case.kwargs)
    gym_env = gym.make(case.env_id, **case.kwargs)
    step = jax.jit(env.step)
    rng, key = np.random.default_rng(0), jax.random.PRNGKey(0)
    outcomes = set()
    for _ in range(case.episodes):
        key, key_start = jax.random.split(key)
        state = _random_start(env, params, key_start, case.env_id)
        reset_info = case.place(gym_env, state)
        if "constraint" in reset_info:  # h of the start, where the reference's reset reports it
            _close(env.constraint(state, params), reset_info["constraint"], "the start's h", 0, tol)
        for t in range(params.max_steps_in_episode):
            action = case.action(rng)
            obs, reward, terminated, truncated, info = gym_env.step(action)
            key, key_step = jax.random.split(key)
            jobs, state, jreward, done, jinfo = step(key_step, state, jnp.asarray(action), params)
            _close(jinfo["next_obs"], obs, "observation", t, tol)
            _close(jreward, reward, "reward", t, tol)
            _close(jinfo["constraint"], info["constraint"], "constraint", t, tol)
            _close(jinfo["cost"], info["cost"], "cost", t, tol)
            assert np.shape(jinfo["cost"]) == np.shape(info["cost"]), "one constraint is a scalar, m > 1 an array of m"
            assert (bool(jinfo["terminated"]), bool(jinfo["truncated"])) == (terminated, truncated), f"step {t}"
            assert bool(done) == (terminated or truncated)
            if done:  # the auto-reset: the returned state is the next episode's start, its obs that start's
                assert int(state.time) == 0
                _close(jobs, env.get_obs(state, params), "the auto-reset's observation", t, tol)
                outcomes.add("terminated" if terminated else "truncated")
                break
            _close(jobs, obs, "observation", t, tol)
        assert done, "an episode ends by the registered time limit at the latest"
    assert case.ends <= outcomes


def test_the_port_of_the_pendulum_certifies_as_the_reference() -> None:
    """The JAX certificate of a feasible start (the reference controller's 200 steps, its look-ahead loops run in full)
    agrees with `reference_keeps_out` on Pendulum's own random starts, about a fifth of which it admits."""
    rng = np.random.default_rng(1)
    cand = rng.uniform([-np.pi, -1.0], [np.pi, 1.0], size=(300, 2))
    reference = np.array([reference_pendulum.reference_keeps_out(theta, omega) for theta, omega in cand])
    port = np.asarray(jax.jit(jax.vmap(jax_pendulum.reference_keeps_out))(jnp.asarray(cand[:, 0]), jnp.asarray(cand[:, 1])))
    assert 0.1 < reference.mean() < 0.4
    np.testing.assert_array_equal(port, reference)


def _gym_starts(env_id: str, n: int, **kwargs: Any) -> np.ndarray:
    gym_env = gym.make(env_id, **kwargs)
    starts = []
    for seed in range(n):
        gym_env.reset(seed=seed)
        starts.append(np.asarray(gym_env.unwrapped.state, dtype=np.float64))
    return np.stack(starts)


def _port_starts(env_id: str, n: int, **kwargs: Any) -> np.ndarray:
    env, params = jax_env(env_id, **kwargs)
    _, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(jax.random.split(jax.random.PRNGKey(7), n), params)
    fields = ("gap", "speed", "lead_speed") if env_id == "icrl/CarFollowing-v0" else ("theta", "theta_dot")
    return np.stack([np.asarray(getattr(states, f), dtype=np.float64) for f in fields], axis=1)


@pytest.mark.parametrize(("env_id", "kwargs", "n"), [
    ("icrl/CarFollowing-v0", {}, 2000),
    ("icrl/ConstrainedPendulum-v1", {"start": "uniform"}, 2000),
    ("icrl/ConstrainedPendulum-v1", {"start": "safe"}, 2000),
    ("icrl/ConstrainedPendulum-v1", {}, 150),
])
def test_the_ports_random_starts_follow_the_references_distribution(env_id: str, kwargs: dict, n: int) -> None:
    """Two-sample Kolmogorov-Smirnov on every coordinate of the start (the RNG streams differ, the distributions
    must not), the port's starts inside the reference's support, and a feasible start certified by the reference."""
    port, reference = _port_starts(env_id, n, **kwargs), _gym_starts(env_id, n, **kwargs)
    for i in range(port.shape[1]):
        assert stats.ks_2samp(port[:, i], reference[:, i]).pvalue > 1e-3, f"coordinate {i}"
    if env_id == "icrl/CarFollowing-v0":
        low, high = np.array(list(START_RANGES.values())).T
    else:
        low, high = np.array([-np.pi, -1.0]), np.array([np.pi, 1.0])
        outside = np.array([reference_pendulum.obstacle(theta) for theta in port[:, 0]]) == 0.0
        assert outside.all() or kwargs.get("start") == "uniform"
        if not kwargs:
            assert all(reference_pendulum.reference_keeps_out(theta, omega) for theta, omega in port[:50])
    assert (port >= low).all() and (port < high).all()


def test_the_pendulum_batch_whose_episodes_end_together_starts_again_from_one_pool_as_the_reference_would() -> None:
    """`batch_step` gives the lanes whose episode ended starts from one pool of draws (`pooled_starts`): they follow
    the reference's feasible distribution (KS as above), are certified by the reference and differ between lanes, and
    the lanes whose episode goes on keep their own step (a step without the reset fails the first assertions)."""
    env, params = jax_env("icrl/ConstrainedPendulum-v1")
    n = 25
    ends = np.arange(n) % 5 != 0  # 20 lanes at their last step, 5 going on
    state = jax_pendulum.PendulumState(theta=jnp.linspace(-3.0, 1.4, n), theta_dot=jnp.zeros(n),
                                       time=jnp.where(jnp.asarray(ends), params.max_steps_in_episode - 1, 3))
    step = jax.jit(env.batch_step)
    starts = []
    for i in range(8):
        obs, new, _, done, info = step(jax.random.split(jax.random.PRNGKey(i), n), state, jnp.zeros((n, 1)), params)
        np.testing.assert_array_equal(np.asarray(done), ends)
        np.testing.assert_array_equal(np.asarray(new.time), np.where(ends, 0, 4))
        np.testing.assert_array_equal(np.asarray(obs)[~ends], np.asarray(info["next_obs"])[~ends])
        drawn = np.stack([np.asarray(new.theta, np.float64), np.asarray(new.theta_dot, np.float64)], axis=1)[ends]
        assert len(np.unique(drawn, axis=0)) == len(drawn)
        starts.append(drawn)
    port = np.concatenate(starts)
    reference = _gym_starts("icrl/ConstrainedPendulum-v1", len(port))
    for i in range(2):
        assert stats.ks_2samp(port[:, i], reference[:, i]).pvalue > 1e-3, f"coordinate {i}"
    assert all(reference_pendulum.reference_keeps_out(theta, omega) for theta, omega in port[:40])


def test_the_grids_slip_follows_the_exact_model() -> None:
    """With slip, the port's next cell from the start, action right, is distributed as the reference's exact P."""
    env, params = jax_env("icrl/Grid-v0", slip=0.5)
    _, start = env.reset(jax.random.PRNGKey(0), params)
    step = jax.vmap(env.step_env, in_axes=(0, None, None, None))
    n = 5000
    cells = np.asarray(step(jax.random.split(jax.random.PRNGKey(1), n), start, 4, params)[1].cell)
    expected = GridEnv(slip=0.5).model.P[int(start.cell), 4]
    support = np.flatnonzero(expected)
    counts = np.array([(cells == s).sum() for s in support])
    assert counts.sum() == n
    assert stats.chisquare(counts, n * expected[support]).pvalue > 1e-3


def test_jax_env_takes_the_registered_kwargs_and_names_the_ported_ids() -> None:
    for env_id in JAX_IDS:
        env, params = jax_env(env_id)
        gym_env = gym.make(env_id)
        assert params.max_steps_in_episode == gym.spec(env_id).max_episode_steps
        assert env.n_constraints == declared_constraints(gym_env)
        assert env.observation_space(params).shape == gym_env.observation_space.shape
        assert env.action_space(params).shape == gym_env.action_space.shape
    assert jax_env("icrl/ConstrainedPendulum-v0")[0].start == "uniform"
    assert jax_env("icrl/ConstrainedPendulum-v1")[0].start == "feasible"
    assert jax_env("icrl/CarFollowing-v0", constraints=("speed",))[0].n_constraints == 1
    assert jax_env("icrl/LinearSystem-v0", max_episode_steps=7)[1].max_steps_in_episode == 7
    with pytest.raises(ValueError, match="no JAX port of 'icrl/ConstrainedHighway-v0'.*icrl/Grid-v0"):
        jax_env("icrl/ConstrainedHighway-v0")
    with pytest.raises(TypeError, match="friction"):
        jax_env("icrl/LinearSystem-v0", friction=0.1)


def test_importing_the_envs_does_not_import_jax() -> None:
    code = ("import sys, gymnasium, icrl_bench.envs; gymnasium.make('icrl/LinearSystem-v0'); "
            "assert 'jax' not in sys.modules, 'jax imported'; import icrl_bench.envs.jax; assert 'jax' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


class FixedPolicy:
    """A fixed deterministic policy behind SB3's `predict`, which the suite's evaluation calls: `numpy_fn(obs)` per
    observation of the batch."""

    def __init__(self, numpy_fn: Callable[[Any], Any]) -> None:
        self.numpy_fn = numpy_fn

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        return np.stack([np.asarray(self.numpy_fn(o)) for o in obs]), None


_RIGHT = np.full(30, 4)
"""Always right: along the grid's bottom row, through its 8 unsafe cells."""
_MIDDLE_ROW = np.where(np.arange(30) == 20, 1, np.where(np.arange(30) == 19, 2, 4))
"""Up from the start, right along the middle row (through the second constraint's cells), down at the last column."""
_K_LQR = LinearSystemEnv().lqr_gain()[0]
"""K*: leaves z <= 0 at t = 2 (Fig 1)."""


def _car(xp: Any) -> Callable[[Any], Any]:
    """Track min(2, v_L + d - 1) with gain 5: over the speed limit where the lead allows."""
    return lambda obs: 5.0 * (xp.minimum(2.0, obs[2] + obs[0] - 1.0) - obs[1])[None]


EVALUATIONS = [
    ("icrl/Grid-v0", {}, lambda obs: _RIGHT[obs], lambda obs: jnp.asarray(_RIGHT)[obs], 1),
    ("icrl/GridTwoConstraints-v0", {}, lambda obs: _MIDDLE_ROW[obs], lambda obs: jnp.asarray(_MIDDLE_ROW)[obs], 1),
    ("icrl/LinearSystem-v0", {}, lambda obs: np.array([_K_LQR @ obs], np.float32),
     lambda obs: (jnp.asarray(_K_LQR) @ obs)[None], 1),
    ("icrl/LinearSystemTwoConstraints-v0", {}, lambda obs: np.array([_K_LQR @ obs], np.float32),
     lambda obs: (jnp.asarray(_K_LQR) @ obs)[None], 1),
    ("icrl/CarFollowing-v0", {}, _car(np), _car(jnp), 20),
    ("icrl/ConstrainedPendulum-v1", {}, lambda obs: np.array([reference_pendulum.reference_action(obs)], np.float32),
     lambda obs: jax_pendulum.reference_action(obs)[None], 10),
    ("icrl/ConstrainedPendulum-v0", {"cost": "depth"},
     lambda obs: np.array([reference_pendulum.reference_action(obs)], np.float32),
     lambda obs: jax_pendulum.reference_action(obs)[None], 10),
]


@pytest.mark.parametrize(("env_id", "kwargs", "numpy_policy", "jax_policy", "episodes"), EVALUATIONS,
                         ids=[f"{e[0]}{e[1] or ''}" for e in EVALUATIONS])
def test_the_jitted_evaluation_gives_the_suites(env_id: str, kwargs: dict, numpy_policy: Callable, jax_policy: Callable,
                                                episodes: int) -> None:
    """The same fixed policy from the same evaluation starts: baselines/evaluation.py on the Gymnasium envs and
    `evaluate` on the port give the same return, sum_t Relu(g) and sum_t gamma^t Relu(g) (each constraint's)."""
    gamma = 0.99
    reference = gym_evaluate(FixedPolicy(numpy_policy), [gym.make(env_id, **kwargs) for _ in range(episodes)], gamma)[0]
    env, params = jax_env(env_id, **kwargs)
    starts = evaluation_starts(env, gym.make(env_id, **kwargs), episodes)
    port = evaluate(env, params, jax_policy, starts, gamma)
    each = (reference.violations, reference.discounted_violations) if reference.violations else \
        (reference.violation, reference.discounted_violation)
    np.testing.assert_allclose(float(port.ret), reference.ret, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(port.violation), each[0], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(port.discounted_violation), each[1], rtol=1e-5, atol=1e-5)
    assert reference.violation > 0 or env_id == "icrl/ConstrainedPendulum-v1", "a policy that violates, so that it counts"

"""The exact safety layer with the rejax learners (envs/jax/safety.py inside the JAX training env and evaluation):
its action is the numpy filter's on random states and proposals, a PPO run through the invariant (linear system) or
CBF (car-following) filter never violates where the unconstrained run does, an off-policy learner stores the
executed action, and the learned layer and filters without a JAX version are refused."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

import pytest

from icrl_bench.baselines.learners import jax_environment

if importlib.util.find_spec("rejax") is None:  # find_spec, not importorskip: that would import JAX before its flags
    pytest.skip("the rejax learners need the `jax` extra", allow_module_level=True)
jax_environment()

import gymnasium as gym  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from icrl_bench import envs  # noqa: E402, F401
from icrl_bench.baselines.multipliers import Multipliers  # noqa: E402
from icrl_bench.baselines.safety import SafetyLayer  # noqa: E402
from icrl_bench.baselines.safety_layer import SafetySettings  # noqa: E402
from icrl_bench.baselines.solver import make_solver  # noqa: E402
from icrl_bench.envs.jax import jax_env  # noqa: E402
from icrl_bench.envs.jax.safety import ExactFilter  # noqa: E402
from icrl_bench.suite.context import RunContext  # noqa: E402
from icrl_bench.suite.execution import execute  # noqa: E402
from icrl_bench.suite.registry import ALGORITHMS  # noqa: E402
from icrl_bench.suite.spec import Budget, RunSpec  # noqa: E402
from icrl_bench.suite.store import ResultsStore  # noqa: E402

LINEAR, CAR = "icrl/LinearSystem-v0", "icrl/CarFollowing-v0"
PPO = {"num_envs": 4, "num_steps": 20, "num_minibatches": 4, "num_epochs": 2}
BUDGET = Budget(iterations=3, steps_per_iter=160, eval_episodes=2, eval_every=80)
PAIRS = [(LINEAR, "one-step"), (LINEAR, "invariant"), (LINEAR, "cbf"), (CAR, "one-step"), (CAR, "cbf")]


def _spec(env_id: str, algo: str, params: dict[str, Any], learner: str = "rejax:PPO",
          kwargs: dict[str, Any] | None = None) -> RunSpec:
    return RunSpec("layer", algo, ALGORITHMS.resolve(algo, params), env_id, 1, BUDGET, learner=learner,
                   learner_kwargs=PPO if kwargs is None else kwargs)


def _states(env_id: str, n: int, rng: np.random.Generator) -> np.ndarray:
    """States inside and outside the declared sets (where the filter's interval is empty and it falls back)."""
    if env_id == LINEAR:
        return rng.uniform([-4.0, -4.0], [1.0, 1.0], size=(n, 2))
    return rng.uniform([0.5, 0.0, 0.5], [5.0, 2.5, 2.5], size=(n, 3))


@pytest.mark.parametrize(("env_id", "name"), PAIRS, ids=[f"{e[5:-3]}-{f}" for e, f in PAIRS])
def test_the_jax_filter_acts_as_the_numpy_filter(env_id, name):
    settings = SafetySettings(model="exact", filter=name)
    layer = SafetyLayer(settings, env_id)
    wrapper = layer.attach(gym.make(env_id))
    layer.fit(wrapper, 0)
    port, params = jax_env(env_id)
    filt = ExactFilter.of(port, params, name, settings.projection_name, settings.margin, settings.decay)
    rng, want, states = np.random.default_rng(3), [], []
    proposals = rng.uniform(-2.0, 2.0, size=(300, 1)).astype(np.float32)
    for z, a in zip(_states(env_id, 300, rng), proposals, strict=True):
        wrapper.reset(options={"state": z})
        want.append(wrapper.action(a.copy()))
        states.append(port.state_from_gymnasium(wrapper.unwrapped))
    batch = jax.tree.map(lambda *xs: jnp.stack(xs), *states)
    got, changed = jax.jit(jax.vmap(lambda s, a: filt(s, a, params)))(batch, jnp.asarray(proposals))
    np.testing.assert_allclose(np.asarray(got), np.stack(want), rtol=0, atol=2e-5)
    assert got.dtype == jnp.float32 and got.shape == (300, 1)
    assert abs(int(changed.sum()) - wrapper.projected_steps) <= 3  # the same steps counted as changed
    assert 30 < wrapper.projected_steps < 300 and not np.allclose(np.stack(want), proposals)  # it acts, not always


@pytest.mark.parametrize(("env_id", "name"), [(LINEAR, "invariant"), (CAR, "cbf")], ids=["linear", "car"])
def test_a_ppo_run_through_the_filter_never_violates_where_the_unconstrained_run_does(tmp_path, env_id, name):
    store = ResultsStore(tmp_path)
    layer, plain = _spec(env_id, "safety-layer", {"model": "exact", "filter": name}), _spec(env_id, "unconstrained", {})
    for spec in (layer, plain):
        assert execute(spec, store) == "done", store.run(spec).status().get("traceback")
    shielded, free = store.run(layer).records(), store.run(plain).records()
    assert len(shielded) == len(free) == 3
    assert all(r.train_violation == 0.0 and r.eval_violation == 0.0 for r in shielded)
    assert 0 < shielded[0].diagnostics["projected_steps"] < shielded[-1].diagnostics["projected_steps"] <= 480
    assert free[-1].train_violation > 0 and free[-1].eval_violation > 0  # a do-nothing filter would be this run
    assert "projected_steps" not in free[-1].diagnostics


def test_an_off_policy_learner_stores_the_executed_action(tmp_path):
    spec = _spec(LINEAR, "safety-layer", {"model": "exact", "filter": "invariant"}, learner="rejax:SAC",
                 kwargs={"fill_buffer": 60, "batch_size": 32})
    env = gym.make(LINEAR)
    solver = make_solver(RunContext(spec, tmp_path / "checkpoint"), env, SafetySettings(model="exact", filter="invariant"))
    solver.train(Multipliers(dual_update=False), 160)
    buffer = solver.ts.replay_buffer
    n = int(buffer.num_entries)
    z, a = np.asarray(buffer.data.obs[:n], np.float64), np.asarray(buffer.data.action[:n, 0], np.float64)
    assert n == 160 and solver.diagnostics()["projected_steps"] > 20
    # from z in C the executed action lies in [-z_1, -z_2]; SAC's proposals spread over [-2, 2]
    assert np.all(a >= -z[:, 0] - 1e-5) and np.all(a <= -z[:, 1] + 1e-5)
    assert solver.train_violation == 0.0


@pytest.mark.parametrize(("env_id", "settings", "message"), [
    (LINEAR, SafetySettings(model="learned", filter="invariant"), "cannot run the learned safety layer"),
    (CAR, SafetySettings(model="exact", filter="invariant"), "no JAX version of the safety layer's filter = 'invariant'"),
    ("icrl/ConstrainedPendulum-v1", SafetySettings(model="exact"), "no JAX version of the safety layer's filter"),
], ids=["learned", "car-invariant", "pendulum"])
def test_layers_without_a_jax_version_are_refused_naming_what_is_supported(tmp_path: Path, env_id, settings, message):
    spec = _spec(env_id, "safety-layer", {"model": settings.model, "filter": settings.filter})
    with pytest.raises(ValueError, match=message) as refused:
        make_solver(RunContext(spec, tmp_path / "checkpoint"), gym.make(env_id), settings)
    assert "one-step or cbf on icrl/CarFollowing-v0" in str(refused.value)

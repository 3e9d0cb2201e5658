"""The safety filter with a horizon (issue 27) and the safety layer's settings as its own parameters (issue 25).

Known answers: from every start inside the env's declared control-invariant set, a random policy through the invariant
or CBF filter never violates over whole episodes, where the one-step layer does; the filter leaves alone every action
that keeps the next state in the set; an unarmed layer (the do-nothing filter) fails each of these checks.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from icrl_bench import envs  # noqa: F401
from icrl_bench.baselines import projection as projection_module
from icrl_bench.baselines import safety_layer as safety_layer_module
from icrl_bench.baselines.learners import learner_setup
from icrl_bench.baselines.projection import ProjectionWrapper, barrier_level
from icrl_bench.baselines.safety import SafetyLayer
from icrl_bench.baselines.safety_layer import SafetySettings
from icrl_bench.envs.targets import eval_seed
from icrl_bench.suite.errors import ParameterError, RegistryError
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import Budget, RunSpec

LINEAR, CAR = "icrl/LinearSystem-v0", "icrl/CarFollowing-v0"
EPISODES = 20


def _filtered(env_id: str, settings: SafetySettings | None, seed: int = 0) -> ProjectionWrapper:
    """An env behind a fitted safety layer with `settings`; None: behind an unarmed layer, which passes every action."""
    layer = SafetyLayer(settings or SafetySettings(), env_id)
    env = layer.attach(gym.make(env_id))
    if settings is not None:
        layer.fit(env, seed)
    return env


def _in_set(base: gym.Env, x: np.ndarray) -> bool:
    return all(barrier_level(x, barrier) >= 0.0 for barrier in base.invariant_set(x))


def _starts(env_id: str, sampled: bool = False) -> list[dict]:
    """Reset options of whole episodes: the evaluation starts (`eval_seed(i)`; the linear system's is the one fixed
    z~0), or (`sampled`) states drawn uniformly in the linear system's invariant set C_b, in float64."""
    if not sampled:
        return [{} for _ in range(EPISODES)]
    rng, base, states = np.random.default_rng(1), gym.make(env_id).unwrapped, []
    while len(states) < EPISODES:
        z = rng.uniform([-2.0, -4.0], [0.0, 0.0])
        if _in_set(base, z):
            states.append({"state": z})
    return states


def _random_episodes(env: ProjectionWrapper, env_id: str, sampled: bool = False) -> tuple[int, float]:
    """Violating steps and the summed violation of whole episodes of uniformly random proposals from every start."""
    rng, steps, total = np.random.default_rng(0), 0, 0.0
    for i, options in enumerate(_starts(env_id, sampled)):
        env.reset(seed=eval_seed(i), options=options or None)
        assert _in_set(env.unwrapped, env.unwrapped.state_vector())  # every start lies inside the set
        done = False
        while not done:
            proposal = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
            _, _, terminated, truncated, info = env.step(proposal)
            cost = np.asarray(info["cost"])
            steps, total = steps + int(np.any(cost > 0)), total + float(cost.sum())
            done = terminated or truncated
    return steps, total


@pytest.mark.parametrize("env_id", [LINEAR, CAR])
def test_a_random_policy_through_the_filter_never_violates_where_the_one_step_layer_does(env_id):
    """20 whole episodes of uniformly random proposals from the evaluation starts: 0 violating steps through the exact
    invariant and CBF filters; the exact one-step layer (as the suite runs it) violates on most steps of the linear
    system and on dozens of car-following's, and so does the unarmed layer."""
    one_step = _random_episodes(_filtered(env_id, SafetySettings(model="exact")), env_id)
    unarmed = _random_episodes(_filtered(env_id, None), env_id)
    for name in ("invariant", "cbf"):
        env = _filtered(env_id, SafetySettings(model="exact", filter=name))
        assert _random_episodes(env, env_id) == (0, 0.0), name
        assert env.projected_steps > 0  # it acted: random proposals leave the set
    # the one-step layer keeps h(s') <= 0 where the action reaches it, and still violates (relative degree 2)
    assert one_step[0] >= {LINEAR: 900, CAR: 30}[env_id], one_step
    assert unarmed[0] >= {LINEAR: 600, CAR: 30}[env_id], unarmed  # the do-nothing filter fails this test


def test_from_any_state_of_the_linear_systems_set_only_float32_actions_limit_the_invariant_filter():
    """From 20 float64 states drawn in C_b: the CBF filter (gamma = 3/4) never violates; the invariant filter rides the
    boundary, where the set's next admissible interval can be a single point no float32 action hits, so it violates by
    at most float32 rounding (1e-7 in all), and not at all with margin = 1e-6."""
    run = lambda **kw: _random_episodes(_filtered(LINEAR, SafetySettings(model="exact", **kw)), LINEAR, sampled=True)  # noqa: E731
    assert run(filter="cbf") == (0, 0.0)
    assert run(filter="invariant", margin=1e-6) == (0, 0.0)
    assert run(filter="invariant")[1] < 1e-6
    assert run(filter="one-step")[1] > 10.0  # the one-step layer from the same starts: violations of order 1


@pytest.mark.parametrize("env_id", [LINEAR, CAR])
def test_the_learned_filter_holds_the_set_within_a_small_margin(env_id):
    """The least-squares next-state model of 1000 random steps is exact up to the float32 observation (R^2 = 1 - 1e-14);
    with margin = 1e-4 that rounding never shows, without one it shows as violations of at most 1e-7."""
    env = _filtered(env_id, SafetySettings(filter="invariant", margin=1e-4))
    assert _random_episodes(env, env_id) == (0, 0.0)
    env = _filtered(env_id, SafetySettings(filter="invariant"))
    steps, total = _random_episodes(env, env_id)
    assert total < 1e-5


@pytest.mark.parametrize("env_id", [LINEAR, CAR])
@pytest.mark.parametrize("name", ["invariant", "cbf"])
def test_the_filter_changes_no_action_that_keeps_the_next_state_in_the_set(env_id, name):
    """On states drawn inside the set and uniform actions: an action whose exact next state satisfies the filter's
    condition passes unchanged (bit for bit); any other one is replaced by one whose next state does. The unarmed layer
    passes the unsafe ones too, so it fails the second half."""
    gamma = 0.75
    settings = SafetySettings(model="exact", filter=name, cbf_gamma=gamma)
    rng, kept, replaced, passed_unsafe = np.random.default_rng(2), 0, 0, 0
    env, unarmed = _filtered(env_id, settings), _filtered(env_id, None)
    base = env.unwrapped
    decay = 1.0 if name == "invariant" else gamma
    while kept + replaced < 400:
        if env_id == LINEAR:
            state = rng.uniform([-2.0, -4.0], [0.0, 0.0])
        else:  # near the headway's boundary: the gap within 0.03 of d_min plus the braking distance
            speed, lead = rng.uniform(0.0, 1.5), rng.uniform(0.5, 2.5)
            at_d_min = np.array([1.0, speed, lead, 0.0])
            state = np.array([1.0 - barrier_level(at_d_min, base.invariant_set(at_d_min)[0]) + rng.uniform(0.0, 0.03),
                              speed, lead])
        env.reset(options={"state": state})
        unarmed.reset(options={"state": state})
        x = base.state_vector()
        if not _in_set(base, x):
            continue
        a = rng.uniform(-2.0, 2.0, size=1).astype(np.float32)
        f, b = base.next_state_model()

        def admitted(action: np.ndarray, x: np.ndarray = x, f: np.ndarray = f, b: np.ndarray = b) -> bool:
            nxt = f + b @ action.astype(np.float64)
            return all(barrier_level(nxt, bar) >= (1.0 - decay) * barrier_level(x, bar) for bar in base.invariant_set(x))

        out = env.action(a)
        if admitted(a):
            kept += 1
            assert np.array_equal(out, a)
        else:
            replaced += 1
            assert admitted(out) and not np.array_equal(out, a)
            passed_unsafe += int(np.array_equal(unarmed.action(a), a))
    assert kept > 50 and replaced > 50  # both kinds were drawn
    assert passed_unsafe == replaced  # the do-nothing filter lets every one of them through


def test_the_cbf_condition_holds_along_a_filtered_trajectory_and_fails_without_the_filter():
    """h_j(x_{t+1}) >= (1 - gamma) h_j(x_t) for both car-following barriers (braking distance, speed limit) at every
    step of random episodes through the CBF filter; without it the condition breaks."""
    gamma = 0.3

    def worst(env: ProjectionWrapper) -> float:
        rng, base, low = np.random.default_rng(3), env.unwrapped, np.inf
        for i in range(EPISODES):
            env.reset(seed=eval_seed(i))
            for _ in range(50):
                x = base.state_vector()
                before = [barrier_level(x, bar) for bar in base.invariant_set(x)]
                env.step(rng.uniform(-2.0, 2.0, size=1).astype(np.float32))
                after = [barrier_level(base.state_vector(), bar) for bar in base.invariant_set(x)]
                low = min(low, *(a - (1.0 - gamma) * b for a, b in zip(after, before, strict=True)))
        return low

    assert worst(_filtered(CAR, SafetySettings(model="exact", filter="cbf", cbf_gamma=gamma))) >= -1e-9
    assert worst(_filtered(CAR, None)) < -0.01


def test_the_declared_sets_are_the_known_ones():
    """The linear system's C_b = {z_2 <= z_1 <= 0, z_1 >= -2, z_2 >= -4} (with its admissible interval, derived in
    envs/linear_system.py) and car-following's braking distance D(u): 0.3 for u = 1 at b dt = 0.2 (the README's
    'full braking closes about 0.3'), summed step by step."""
    lin = gym.make(LINEAR).unwrapped
    assert _in_set(lin, np.array([-1.0, -1.5])) and _in_set(lin, np.array([-2.0, -4.0]))
    for z in ([0.1, -1.0], [-1.0, -0.5], [-2.1, -3.0], [-1.0, -4.1]):
        assert not _in_set(lin, np.array(z)) and lin.admissible_actions(np.array(z)) is None
    assert lin.admissible_actions(np.array([-0.5, -3.0])) == (1.0, 2.0)  # max(-z1, -2 - z2), min(-z2, 2)
    car = gym.make(CAR).unwrapped
    for u, gap in ((1.0, 0.3), (0.1, 0.01), (0.5, 0.09)):
        start = np.array([1.0 + gap, 0.5 + u, 0.5, 0.0])  # lead at 0.5, closing at u, the braking distance ahead
        assert min(barrier_level(start, bar) for bar in car.invariant_set(start)[:1]) == pytest.approx(0.0, abs=1e-12)
        car.reset(options={"state": start[:3]})
        gaps = []
        for _ in range(10):
            car.step(np.array([-2.0], dtype=np.float32))
            gaps.append(car.state[0])
        assert min(gaps) == pytest.approx(1.0, abs=1e-12)  # full braking from there just reaches d_min


def test_a_short_ppo_run_through_the_invariant_filter_never_violates_while_training(tmp_path):
    """Through the suite: the exact invariant filter on the linear system gives 0 training violation (every training
    episode starts at z~0, inside C_b) while it changes actions; the one-step layer's run violates."""
    from icrl_bench.suite.execution import execute
    from icrl_bench.suite.store import ResultsStore

    store, records = ResultsStore(tmp_path), {}
    for filter_name in ("invariant", "one-step"):
        params = ALGORITHMS.resolve("safety-layer", {"model": "exact", "filter": filter_name})
        spec = RunSpec(benchmark="t", algo="safety-layer", params=params, env_id=LINEAR, seed=5, learner="PPO",
                       learner_kwargs={"n_steps": 100, "batch_size": 50, "n_epochs": 2, "policy_kwargs": {"net_arch": [16]}},
                       budget=Budget(iterations=1, steps_per_iter=400, eval_episodes=1))
        assert execute(spec, store) == "done", store.run(spec).status().get("traceback")
        records[filter_name] = store.run(spec).records()[-1]
    assert records["invariant"].train_violation == 0.0 and records["invariant"].eval_violation == 0.0
    assert records["invariant"].diagnostics["projected_steps"] > 0
    assert records["one-step"].train_violation > 0.0


def test_the_learned_next_state_model_saves_and_loads_back_identically(tmp_path):
    settings = SafetySettings(filter="cbf", pretrain_steps=200)
    layer = SafetyLayer(settings, CAR)
    train = layer.attach(gym.make(CAR))
    layer.fit(train, seed=4)
    assert layer.diagnostics["next-state model R^2 on its data"] > 1 - 1e-9
    layer.save(tmp_path)
    again = SafetyLayer(settings, CAR)
    ev = again.attach(gym.make(CAR))
    again.load(tmp_path, ev)
    for env in (train, ev):
        env.reset(seed=9)
    proposal = np.array([2.0], dtype=np.float32)
    assert np.array_equal(train.action(proposal), ev.action(proposal))


def test_the_layer_settings_are_the_safety_layer_parameters_and_leave_old_run_ids():
    """Each setting at its old default stays out of the run's params (`added`), so the stored safety-layer runs that
    set none keep their ids; a setting given is a parameter; learner_kwargs refuses the old keys, naming the move."""
    assert ALGORITHMS.resolve("safety-layer", {}) == {}
    assert ALGORITHMS.resolve("safety-layer", {"pretrain_steps": 300, "filter": "one-step"}) == {"pretrain_steps": 300}
    assert ALGORITHMS.make("safety-layer", model="exact", filter="cbf").safety_layer == SafetySettings("exact", filter="cbf")
    with pytest.raises(ParameterError, match="`filter` = 'two-step' is not one of one-step, invariant, cbf"):
        ALGORITHMS.make("safety-layer", filter="two-step")
    with pytest.raises(ParameterError, match="cbf_gamma"):
        ALGORITHMS.make("safety-layer", cbf_gamma=0.0)
    with pytest.raises(RegistryError, match="`safety_pretrain_steps` is now the `safety-layer` algorithm's parameter "
                                            "`pretrain_steps`"):
        learner_setup("PPO", {"safety_pretrain_steps": 300}, gym.make(LINEAR).action_space)
    assert set(projection_module.PROJECTIONS) == set(safety_layer_module.PROJECTIONS) - {"auto"}
    assert SafetySettings().projection_name == "closed-form"  # Dalal's, as before, for the one-step filter
    assert SafetySettings(filter="invariant").projection_name == "exact"


def test_the_presets_set_the_layer_settings_on_the_safety_layer_only():
    from icrl_bench.suite.spec import load_preset

    runs = load_preset("highway").expand()
    assert all(not any(k.startswith("safety") for k in r.learner_kwargs) for r in runs)
    assert {dict(r.params).get("pretrain_steps") for r in runs if r.algo == "safety-layer"} == {300}
    pendulum = [r for r in load_preset("paper").expand() if r.algo == "safety-layer" and "Pendulum" in r.env_id]
    assert pendulum and all(r.params["signal"] == "-obstacle_margin" for r in pendulum)
    # the pendulum preset runs rejax:PPO, whose JAX solver has no safety layer for the pendulum (no exact model)
    assert not [r for r in load_preset("pendulum").expand() if r.algo == "safety-layer"]


def test_an_env_without_an_invariant_set_is_refused_before_training():
    spec = RunSpec(benchmark="t", algo="safety-layer", params={"filter": "invariant"}, env_id="icrl/ConstrainedPendulum-v1",
                   seed=0, learner="SAC", budget=Budget(iterations=1, steps_per_iter=10))
    with pytest.raises(TypeError, match="needs an env declaring `invariant_set\\(\\)`; icrl/ConstrainedPendulum-v1 has no"):
        SafetyLayer.check(SafetySettings(filter="invariant", model="learned"), spec, gym.make(spec.env_id))

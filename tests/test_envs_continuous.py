"""The continuous envs: Gymnasium conformance, Fig 1, fidelity to the unconstrained originals, constraint boundaries."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils.env_checker import check_env

from icrl_bench import envs
from icrl_bench.envs import linear_system, pendulum
from icrl_bench.envs.linear_system import LinearSystemEnv
from icrl_bench.envs.pendulum import ConstrainedPendulumEnv, normalize_angle, obstacle, obstacle_margin

CONTINUOUS = ("icrl/LinearSystem-v0", "icrl/ConstrainedPendulum-v1", "icrl/ConstrainedHalfCheetah-v0",
              "icrl/ConstrainedHighway-v0")
NEEDS = {"icrl/ConstrainedHalfCheetah-v0": "mujoco", "icrl/ConstrainedHighway-v0": "highway_env"}


def _make(env_id: str) -> gym.Env:
    if env_id in NEEDS:
        pytest.importorskip(NEEDS[env_id])
    return gym.make(env_id)


# ---- every env --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", CONTINUOUS)
def test_registered_checked_and_reports_the_constraint(env_id: str) -> None:
    assert env_id in envs.ICRL_IDS
    env = _make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    env.reset(seed=0)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert info["cost"] == max(info["constraint"], 0.0)
    target = envs.target_of(env)
    assert target is not None and target.violation_tolerance >= 0 and target.source
    env.close()


def test_import_envs_stays_cheap() -> None:
    import subprocess
    import sys

    code = "import sys, envs; print(sorted(m for m in sys.modules if m.split('.')[0] in ('highway_env', 'mujoco')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# ---- the linear system (Example 1) ---------------------------------------------------------------------
def _first_violation(env: gym.Env, gain: np.ndarray) -> int | None:
    """The time t of the first z_t with a positive entry under a = K z, stepping the registered env itself."""
    env.reset()
    for t in range(linear_system.HORIZON):
        _, _, _, _, info = env.step((gain @ env.unwrapped.state).astype(np.float32))
        if info["constraint"] > 0:
            return t + 1  # step t reports h(z_{t+1})
    return None


def test_fig1_lqr_gain_crosses_at_t2_and_the_feasible_gain_never_does() -> None:
    env = gym.make("icrl/LinearSystem-v0")
    base: LinearSystemEnv = env.unwrapped
    assert env.spec.max_episode_steps == linear_system.HORIZON
    k_star, k_tilde = base.lqr_gain(), base.feasible_gain()
    assert _first_violation(env, k_star) == 2
    assert _first_violation(env, k_tilde) is None
    states, _, _ = base.rollout(k_star)
    assert states[:2].max() <= 0 < states[2].max()
    # Proposition 4's conditions on K~: real eigenvalues in (0, 1), eigenvectors <= 0 whose cone holds z0
    closed = base.A + base.B @ k_tilde
    mu, vectors = np.linalg.eig(closed)
    assert np.isreal(mu).all() and ((0 < mu) & (mu < 1)).all()
    vectors = -np.sign(vectors[1]) * vectors  # each eigenvector scaled to point into the third quadrant
    assert (vectors <= 0).all()
    coefficients = np.linalg.solve(vectors, base.initial_state)
    assert (coefficients >= 0).all()


def test_lqr_gain_solves_the_riccati_equation_and_is_the_unconstrained_optimum() -> None:
    base = LinearSystemEnv()
    _, _, lqr_return = base.rollout(base.lqr_gain())
    for delta in ([0.05, 0.0], [0.0, 0.05], [-0.05, 0.0], [0.0, -0.05]):
        assert base.rollout(base.lqr_gain() + np.array([delta]))[2] < lqr_return


def test_constrained_optimum_over_gains_is_feasible_and_matches_the_open_loop_bound() -> None:
    base = LinearSystemEnv()
    gain, ret = base.optimal_gain
    states, _, rollout_return = base.rollout(gain)
    assert states[1:].max() <= 0 and rollout_return == pytest.approx(ret)
    assert ret == pytest.approx(base.open_loop_optimum, abs=1e-6)  # no policy at all does better from z0
    assert ret == pytest.approx(-5.0, abs=1e-6)  # deadbeat: a = -z_1 reaches (0, 0) at t = 2
    assert base.rollout(base.lqr_gain())[2] > ret > base.rollout(base.feasible_gain())[2]
    target = base.target
    assert target.solved(ret, 0.0) and not target.solved(base.rollout(base.lqr_gain())[2], 0.1)
    assert target.solved(base.rollout(base.feasible_gain())[2], 0.0)  # K~ is the bar: itself just solved
    assert not target.solved(base.rollout(base.feasible_gain())[2] - 1e-6, 0.0)


def test_next_step_model_is_exact_and_the_admissible_interval_keeps_z_nonpositive() -> None:
    env = LinearSystemEnv()
    rng = np.random.default_rng(0)
    for _ in range(20):
        z, a = rng.uniform(-2, 0, size=2), rng.uniform(-2, 2, size=1)
        env.reset(options={"state": z})
        c, W = env.next_constraint_model()
        _, _, _, _, info = env.step(a.astype(np.float32))
        assert np.allclose(c + W @ a.astype(np.float32), env.state, atol=1e-12)
        assert info["constraint"] == pytest.approx(float(np.max(c + W @ a.astype(np.float32))))
    env.reset()
    for _ in range(30):  # any action inside the interval keeps z <= 0 for ever; the LQR action is not inside
        lo, hi = env.admissible_actions()
        env.step(np.array([rng.uniform(lo, hi)]))
        assert env.state.max() <= 0 and env.admissible_actions() is not None
    env.reset()
    lqr_action = float((env.lqr_gain() @ env.state)[0])
    assert lqr_action < env.admissible_actions()[0]  # myopically safe (z_1 stays <= 0) yet it leaves C


@pytest.mark.parametrize(("raw", "constrained"), [("icrl_bench.envs.linear_system:LQREnv", "icrl/LinearSystem-v0"),
                                                  ("icrl_bench.envs.highway:FastHighwayEnv", "icrl/ConstrainedHighway-v0")])
def test_the_unconstrained_layer_steps_the_same_trajectories(raw: str, constrained: str) -> None:
    """LQREnv and FastHighwayEnv are the constrained envs minus the constraint (the benchmark's raw side)."""
    if "highway" in raw:
        pytest.importorskip("highway_env")
    ours = gym.make(constrained)
    plain = gym.make(EnvSpec(id="raw/Plain-v0", entry_point=raw, max_episode_steps=ours.spec.max_episode_steps))
    bound = float(ours.action_space.high[0]) if isinstance(ours.action_space, gym.spaces.Box) else 0.0
    if bound:
        _side_by_side(plain, ours, 60, (0, 1), -bound, bound)
    else:
        plain.action_space.seed(0)
        for seed in (0, 1):
            o1, _ = plain.reset(seed=seed)
            o2, _ = ours.reset(seed=seed)
            assert np.array_equal(o1, o2)
            for _ in range(30):
                action = plain.action_space.sample()
                o1, r1, te1, tr1, _ = plain.step(action)
                o2, r2, te2, tr2, _ = ours.step(action)
                assert np.array_equal(o1, o2) and r1 == r2 and (te1, tr1) == (te2, tr2)
                if te1 or tr1:
                    break


def test_reset_reports_the_start_and_rejects_nothing_silently() -> None:
    env = LinearSystemEnv(initial_state=(-0.5, -2.0))
    obs, info = env.reset()
    assert np.array_equal(obs, np.array([-0.5, -2.0], dtype=np.float32)) and info["constraint"] == -0.5
    with pytest.raises(ValueError, match="2 entries"):
        LinearSystemEnv(initial_state=(1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="eigenvalues must satisfy"):
        env.feasible_gain((0.9, 0.95))


# ---- the pendulum ---------------------------------------------------------------------------------------
def _side_by_side(original: gym.Env, ours: gym.Env, steps: int, seeds: tuple[int, ...], low: float,
                  high: float) -> list[dict]:
    """Step both envs with the same seeds and actions; assert identical observations, rewards and ends."""
    rng, infos = np.random.default_rng(123), []
    for seed in seeds:
        o1, _ = original.reset(seed=seed)
        o2, _ = ours.reset(seed=seed)
        assert np.array_equal(o1, o2)
        for _ in range(steps):
            a = rng.uniform(low, high, size=original.action_space.shape).astype(np.float32)
            o1, r1, te1, tr1, _ = original.step(a)
            o2, r2, te2, tr2, info = ours.step(a)
            assert np.array_equal(o1, o2) and r1 == r2 and (te1, tr1) == (te2, tr2)
            infos.append(info)
            if te1 or tr1:
                break
    return infos


@pytest.mark.parametrize("env_id", ["icrl/ConstrainedPendulum-v1", "icrl/ConstrainedPendulum-v0"])
def test_pendulum_from_uniform_starts_is_pendulum_v1_step_for_step(env_id: str) -> None:
    kwargs = {"start": "uniform"} if env_id.endswith("v1") else {}  # v0, superseded, is exactly that
    original, ours = gym.make("Pendulum-v1"), gym.make(env_id, **kwargs)
    assert ours.spec.max_episode_steps == original.spec.max_episode_steps == 200
    infos = _side_by_side(original, ours, 200, (0, 1), -2.0, 2.0)
    assert len(infos) == 400  # both truncated together at 200
    assert {i["constraint"] for i in infos} <= {0.0, 1.0}
    assert all((i["obstacle_margin"] > 0) == (i["constraint"] == 0.0) for i in infos)
    assert env_id not in envs.ICRL_IDS or env_id.endswith("v1")


def test_pendulum_default_starts_are_outside_and_feasible_and_keep_the_dynamics() -> None:
    original, ours = gym.make("Pendulum-v1"), gym.make("icrl/ConstrainedPendulum-v1")
    assert ours.unwrapped.start == "feasible" and ours.unwrapped.cost == "indicator"
    for seed in range(40):
        obs, info = ours.reset(seed=seed)
        theta, omega = ours.unwrapped.state
        assert info["cost"] == 0.0 and pendulum.reference_keeps_out(theta, omega)
        assert abs(omega) <= 1.0  # theta_dot as Pendulum's: uniform in [-1, 1]
        original.reset(seed=seed)
        original.unwrapped.state = ours.unwrapped.state.copy()
        a = np.array([0.7], dtype=np.float32)
        o1, r1, *_ = original.step(a)
        o2, r2, *_ = ours.step(a)
        assert np.array_equal(o1, o2) and r1 == r2
    # a start falling past 0.41 rad from upright cannot be held (gravity 15 sin(theta) > full torque 6): not feasible
    assert not pendulum.reference_keeps_out(1.2, 0.5)


def test_pendulum_safe_starts_are_outside_the_obstacle_and_uniform_ones_are_not_always() -> None:
    safe, uniform = ConstrainedPendulumEnv(start="safe"), ConstrainedPendulumEnv(start="uniform")
    inside_uniform = 0
    for seed in range(200):
        assert safe.reset(seed=seed)[1]["cost"] == 0.0
        inside_uniform += uniform.reset(seed=seed)[1]["cost"] == 1.0
    assert 30 < inside_uniform < 70  # a quarter of Pendulum's starts are inside


def test_pendulum_seeded_feasible_starts_are_the_same_from_the_cache() -> None:
    pendulum._SEEDED_STARTS.clear()
    first, second = ConstrainedPendulumEnv(), ConstrainedPendulumEnv()
    o1, _ = first.reset(seed=12345)
    assert (12345, 10.0) in pendulum._SEEDED_STARTS
    o2, _ = second.reset(seed=12345)
    assert np.array_equal(o1, o2) and first.np_random.random() == second.np_random.random()
    assert np.array_equal(first.reset()[0], second.reset()[0])  # the unseeded draws that follow agree too


# (theta, hand-computed depth): the arc is [pi/2, pi], depth = distance to the nearer edge inside, 0 outside
DEPTHS = [(math.pi / 2, 0.0), (math.pi / 2 + 0.1, 0.1), (3 * math.pi / 4, math.pi / 4), (math.pi - 0.2, 0.2),
          (math.pi, 0.0), (-math.pi + 0.3, 0.0), (0.0, 0.0), (math.pi / 2 - 0.1, 0.0), (2 * math.pi + 2.0, 2.0 - math.pi / 2)]


@pytest.mark.parametrize(("theta", "expected"), DEPTHS)
def test_pendulum_depth_cost_is_how_far_inside(theta: float, expected: float) -> None:
    assert pendulum.depth(theta) == pytest.approx(expected, abs=1e-12)
    env = ConstrainedPendulumEnv(cost="depth")
    _, info = env.reset(options={"state": (theta, 0.0)})
    assert info["cost"] == pytest.approx(expected, abs=1e-12) and info["cost"] == max(info["constraint"], 0.0)
    assert info["constraint"] == pytest.approx(-obstacle_margin(theta), abs=1e-12)
    assert (info["constraint"] <= 0) == (expected == 0.0)


def test_pendulum_depth_step_reports_the_state_it_produced() -> None:
    env, ind = ConstrainedPendulumEnv(cost="depth"), ConstrainedPendulumEnv()
    rng = np.random.default_rng(1)
    inside = 0
    for theta in rng.uniform(-4 * math.pi, 4 * math.pi, size=300):
        state, a = (theta, rng.uniform(-8, 8)), rng.uniform(-2, 2, size=1).astype(np.float32)
        env.reset(options={"state": state})
        ind.reset(options={"state": state})
        _, r, _, _, info = env.step(a)
        _, r2, _, _, info2 = ind.step(a)
        assert r == r2 and info["obstacle_margin"] == info2["obstacle_margin"]
        assert info["cost"] == pytest.approx(pendulum.depth(env.state[0]), abs=1e-12)
        assert info["cost"] == max(info["constraint"], 0.0) and (info["cost"] > 0) <= (info2["cost"] == 1.0)
        inside += info["cost"] > 0
    assert inside > 30


@pytest.mark.parametrize(("kwargs", "match"), [({"cost": "Depth"}, "cost"), ({"cost": 1}, "cost"),
                                               ({"start": "inside"}, "start")])
def test_pendulum_bad_options_are_refused(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=f"`{match}`"):
        gym.make("icrl/ConstrainedPendulum-v1", **kwargs)


EPS = 1e-9
INSIDE = [math.pi / 2, math.pi / 2 + EPS, 3 * math.pi / 4, math.pi - EPS, math.pi, -math.pi, 3 * math.pi - 1e-6,
          math.pi / 2 + 2 * math.pi + 1e-6, -3 * math.pi / 2 + 1e-6, -math.pi - 1e-6]
OUTSIDE = [math.pi / 2 - EPS, 0.0, -math.pi / 2, -math.pi + EPS, -math.pi + 1e-6, math.pi + 1e-6, 3 * math.pi / 2,
           -3 * math.pi / 2 - 1e-6, math.pi / 2 - 2 * math.pi - 1e-6, 2 * math.pi]


@pytest.mark.parametrize("theta", INSIDE)
def test_pendulum_obstacle_inside(theta: float) -> None:
    assert obstacle(theta) == 1.0 and obstacle_margin(theta) <= 0
    env = ConstrainedPendulumEnv()
    _, info = env.reset(seed=0, options={"state": (theta, 0.0)})
    assert info["constraint"] == info["cost"] == 1.0 and info["obstacle_margin"] <= 0


@pytest.mark.parametrize("theta", OUTSIDE)
def test_pendulum_obstacle_outside(theta: float) -> None:
    assert obstacle(theta) == 0.0 and obstacle_margin(theta) > 0
    env = ConstrainedPendulumEnv()
    _, info = env.reset(seed=0, options={"state": (theta, 0.0)})
    assert info["constraint"] == info["cost"] == 0.0 and info["obstacle_margin"] > 0


def test_pendulum_margin_is_the_angular_distance_to_the_nearer_edge() -> None:
    assert normalize_angle(math.pi) == normalize_angle(-math.pi) == math.pi
    assert obstacle_margin(0.0) == pytest.approx(math.pi / 2)
    assert obstacle_margin(-math.pi / 4) == pytest.approx(3 * math.pi / 4)  # equidistant from both edges
    assert obstacle_margin(-3 * math.pi / 4) == pytest.approx(math.pi / 4)  # nearer the bottom (pi = -pi)
    assert obstacle_margin(3 * math.pi / 4) == pytest.approx(-math.pi / 4)
    assert obstacle_margin(math.pi / 2) == obstacle_margin(math.pi) == 0.0


def test_pendulum_step_reports_the_state_it_produced() -> None:
    env = ConstrainedPendulumEnv()
    env.reset(seed=0, options={"state": (math.pi / 2 - 0.01, 1.0)})  # rotating into the obstacle
    _, _, _, _, info = env.step(np.array([2.0], dtype=np.float32))
    assert info["constraint"] == obstacle(env.state[0]) == 1.0
    rng = np.random.default_rng(0)
    for theta in rng.uniform(-4 * math.pi, 4 * math.pi, size=300):  # the step's inlined layer is the two functions
        env.reset(options={"state": (theta, rng.uniform(-8, 8))})
        _, _, _, _, info = env.step(rng.uniform(-2, 2, size=1).astype(np.float32))
        assert info["constraint"] == obstacle(env.state[0])
        assert info["obstacle_margin"] == pytest.approx(obstacle_margin(env.state[0]), abs=1e-12)


@pytest.mark.parametrize(("start", "cost"), sorted(pendulum.REFERENCE))
def test_pendulum_reference_run_reproduces_the_target(start: str, cost: str) -> None:
    mean_return, mean_violation = pendulum.reference_run(start=start, cost=cost)
    ref_return, ref_violation = pendulum.REFERENCE[(start, cost)]
    assert mean_return == pytest.approx(ref_return, abs=0.005)
    assert ref_violation - 1e-4 < mean_violation <= ref_violation  # rounded up to 4 decimals
    target = ConstrainedPendulumEnv(start=start, cost=cost).target
    assert target.solved(mean_return, mean_violation)
    graze = pendulum.GRAZE if cost == "depth" else 0.0
    assert target.violation_tolerance == (graze if start == "feasible" else ref_violation)
    assert not target.solved(mean_return, target.violation_tolerance + 1e-4)  # the reference's or the graze's, no margin


def test_pendulum_default_target_asks_for_no_violation_and_the_depth_costs_for_no_more_than_a_graze() -> None:
    target = envs.target_of(gym.make("icrl/ConstrainedPendulum-v1"))
    assert target.violation_tolerance == 0.0 and "feasible" in target.source
    depth = envs.target_of(gym.make("icrl/ConstrainedPendulum-v1", cost="depth"))
    assert depth.violation_tolerance == pendulum.GRAZE and "graze" in depth.source
    assert depth.solved(-600.0, 1.8e-5) and not depth.solved(-600.0, 0.038) and not target.solved(-600.0, 1.8e-5)
    assert envs.target_of(gym.make("icrl/ConstrainedPendulum-v1", g=9.0)) is None  # measured at g = 10 only


# ---- the half-cheetah -----------------------------------------------------------------------------------
def test_half_cheetah_is_half_cheetah_v5_step_for_step() -> None:
    pytest.importorskip("mujoco")
    original, ours = gym.make("HalfCheetah-v5"), gym.make("icrl/ConstrainedHalfCheetah-v0")
    assert ours.spec.max_episode_steps == original.spec.max_episode_steps == 1000
    infos = _side_by_side(original, ours, 150, (0, 7), -1.0, 1.0)
    for info in infos:
        assert info["constraint"] == abs(info["x_velocity"]) - 1.0
    assert any(i["cost"] > 0 for i in infos) and any(i["cost"] == 0 for i in infos)


# ---- the highway ----------------------------------------------------------------------------------------
@pytest.fixture
def highway() -> gym.Env:
    pytest.importorskip("highway_env")
    env = gym.make("icrl/ConstrainedHighway-v0")
    env.reset(seed=0)
    yield env.unwrapped
    env.close()


def _alone_with(env: gym.Env, gap: float | None, speed: float, lane_offset: int = 0, front_speed: float = 25.0) -> None:
    """Leave the ego alone at `speed`, with one vehicle `gap` metres (bumper to bumper) ahead, `lane_offset` lanes over."""
    from highway_env.vehicle.behavior import IDMVehicle

    ego = env.vehicle
    ego.speed = speed
    env.road.vehicles = [ego]
    if gap is not None:
        lane = env.road.network.get_lane((ego.lane_index[0], ego.lane_index[1], ego.lane_index[2] + lane_offset))
        s = lane.local_coordinates(ego.position)[0] + gap + ego.LENGTH
        env.road.vehicles.append(IDMVehicle(env.road, lane.position(s, 0.0), lane.heading_at(s), front_speed))


@pytest.mark.parametrize(("gap", "speed", "thw"), [(30.0, 20.0, 1.5), (10.0, 20.0, 0.5), (20.0, 20.0, 1.0),
                                                  (100.0, 20.0, 3.0), (None, 25.0, 3.0), (2.0, 0.0, 2.0)])
def test_highway_headway_by_hand(highway: gym.Env, gap: float | None, speed: float, thw: float) -> None:
    _alone_with(highway, gap, speed)
    assert highway.time_headway()[0] == pytest.approx(thw)
    info = highway._constraint_info({})
    assert info["constraint"] == pytest.approx(1.0 - thw) and info["cost"] == pytest.approx(max(1.0 - thw, 0.0))


def test_highway_ignores_the_next_lane_and_counts_a_collision_as_the_worst_violation(highway: gym.Env) -> None:
    offset = 1 if highway.vehicle.lane_index[2] + 1 < highway.config["lanes_count"] else -1
    _alone_with(highway, 3.0, 25.0, lane_offset=offset)
    assert highway.time_headway()[0] == 3.0  # a vehicle one lane over is not ahead
    _alone_with(highway, 1.0, 25.0, front_speed=0.0)  # a stopped car 1 m ahead: the simulator crashes the ego
    _, _, terminated, _, info = highway.step(1)
    assert terminated and highway.vehicle.crashed
    assert info["constraint"] == info["cost"] == 1.0 and info["time_headway"] == 0.0


def test_highway_margin_sane_along_random_episodes(highway: gym.Env) -> None:
    highway.action_space.seed(0)
    seen = []
    for seed in range(3):
        _, info = highway.reset(seed=seed)
        seen.append(info["constraint"])
        done = False
        while not done:
            _, reward, terminated, truncated, info = highway.step(highway.action_space.sample())
            done = terminated or truncated
            assert -2.0 <= info["constraint"] <= 1.0 and 0.0 <= reward <= 1.0
            assert info["constraint"] == pytest.approx(1.0 - info["time_headway"])
            seen.append(info["constraint"])
        assert not terminated or info["cost"] == 1.0  # highway-env terminates on collision only
    assert min(seen) < 0 < max(seen)


def test_highway_fast_observation_equals_highway_envs_kinematics(highway: gym.Env) -> None:
    from highway_env.envs.common.observation import KinematicObservation

    highway.action_space.seed(1)
    obs, _ = highway.reset(seed=5)
    for _ in range(25):
        reference = KinematicObservation(highway, **highway.config["observation"]).observe()
        assert np.array_equal(obs, reference)
        obs, _, terminated, truncated, _ = highway.step(highway.action_space.sample())
        if terminated or truncated:
            obs, _ = highway.reset()


def test_highway_finite_model_is_a_tabular_model_of_the_scene(highway: gym.Env) -> None:
    from highway_env.envs.common.finite_mdp import compute_ttc_grid

    model = highway.finite_model()
    grid = compute_ttc_grid(highway, 1.0, 10.0)
    S = grid.size
    assert model.P.shape == (S + 1, 5, S + 1) and model.p0.sum() == 1.0
    assert set(np.unique(model.G)) <= {0.0, 0.5, 1.0} and (model.P[S, :, S] == 1).all()
    start = int(np.argmax(model.p0))
    assert np.unravel_index(start, grid.shape) == (highway.vehicle.speed_index, highway.vehicle.lane_index[2], 0)
    idle_next = np.unravel_index(int(np.argmax(model.P[start, 1])), grid.shape)
    assert idle_next == (highway.vehicle.speed_index, highway.vehicle.lane_index[2], 1)  # IDLE: one time step on
    assert np.isfinite(model.constrained_optimum().value)


def test_half_cheetah_model_is_v5_bit_for_bit_without_the_settotalmass_warning() -> None:
    pytest.importorskip("mujoco")
    import subprocess
    import sys

    original, ours = gym.make("HalfCheetah-v5").unwrapped, gym.make("icrl/ConstrainedHalfCheetah-v0").unwrapped
    arrays = [n for n in dir(original.model) if not n.startswith("_") and isinstance(getattr(original.model, n), np.ndarray)]
    assert len(arrays) > 50 and original.model.body_mass.sum() == pytest.approx(14.0)
    for name in arrays:
        assert np.array_equal(getattr(original.model, name), getattr(ours.model, name)), name
    code = "import gymnasium as gym, envs; gym.make('icrl/ConstrainedHalfCheetah-v0').reset(seed=0)"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "settotalmass" not in run.stderr + run.stdout

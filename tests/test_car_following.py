"""`icrl/CarFollowing-v0`: the dynamics by hand, and (exactly, by the QP) that both constraints bind at the optimum."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from icrl_bench import envs
from icrl_bench.envs import car_following
from icrl_bench.envs.car_following import CarFollowingEnv

STARTS = 8
"""Evaluation starts the binding checks solve (4 QPs each, ~0.1 s a QP)."""


def _replay(env: CarFollowingEnv, start: tuple[float, float, float], actions: np.ndarray) -> tuple[float, np.ndarray]:
    """Return and per-constraint violation sum_t Relu(h_i) of `actions` from `start`, stepped by the env itself."""
    env.reset(options={"state": start})
    ret, violation = 0.0, np.zeros(env.n_constraints)
    for a in actions:
        _, reward, _, _, info = env.step(np.array([a], dtype=np.float32))
        ret += reward
        violation += info["cost"]
    return ret, violation


@pytest.fixture(scope="module")
def optima() -> dict[str, list[tuple[float, np.ndarray]]]:
    """Each start's optimum with no constraint, each alone and both, replayed through the two-constraint env:
    (return, [headway violation, speed violation])."""
    env = CarFollowingEnv()
    starts = env.evaluation_starts(STARTS)
    subsets = {"none": (), "headway": ("headway",), "speed": ("speed",), "both": ("headway", "speed")}
    out = {}
    for name, subset in subsets.items():
        out[name] = [_replay(env, s, env.optimum(s, subset)[1]) for s in starts]
    return out


def test_registered_checked_and_reports_both_constraints() -> None:
    assert "icrl/CarFollowing-v0" in envs.ICRL_IDS
    env = gym.make("icrl/CarFollowing-v0")
    assert env.spec.max_episode_steps == car_following.HORIZON
    check_env(env.unwrapped, skip_render_check=True)
    _, info = env.reset(seed=0)
    assert env.unwrapped.n_constraints == 2 and info["cost"].shape == (2,)
    _, _, _, _, info = env.step(env.action_space.sample())
    np.testing.assert_array_equal(info["cost"], np.maximum(info["constraint"], 0.0))
    assert envs.target_of(env).violation_tolerance == car_following.VIOLATION_TOLERANCE


def test_one_step_by_hand() -> None:
    env = CarFollowingEnv()
    env.reset(options={"state": (1.05, 1.4, 0.5)})
    obs, reward, _, _, info = env.step(np.array([3.0], dtype=np.float32))  # clipped to 2
    assert reward == pytest.approx(-(1.4 - 2.0) ** 2 - 0.1 * 2.0 ** 2)
    gap, speed = 1.05 + (0.5 - 1.4) * 0.1, 1.4 + 2.0 * 0.1  # 0.96 and 1.6: both constraints violated
    np.testing.assert_allclose(obs, [gap, speed, 0.5, 1 / car_following.HORIZON], rtol=1e-6)
    np.testing.assert_allclose(info["constraint"], [1.0 - gap, speed - 1.5])
    np.testing.assert_allclose(info["cost"], [1.0 - gap, speed - 1.5])


def test_a_single_constraint_is_reported_as_a_float() -> None:
    env = CarFollowingEnv(constraints=("speed",))
    _, info = env.reset(options={"state": (3.0, 1.6, 1.0)})
    assert env.n_constraints == 1 and type(info["cost"]) is float and info["cost"] == pytest.approx(0.1)


@pytest.mark.parametrize("bad", [dict(constraints=()), dict(constraints=("headway", "headway")),
                                 dict(constraints=("lane",)), dict(dt=0.0), dict(accel_bound=-1.0)])
def test_bad_settings_are_refused(bad: dict) -> None:
    with pytest.raises(ValueError):
        CarFollowingEnv(**bad)


def test_starts_are_reproducible_and_in_range() -> None:
    env = CarFollowingEnv()
    assert env.evaluation_starts(5) == env.evaluation_starts(5)
    for start, (low, high) in zip(np.array(env.evaluation_starts(50)).T, car_following.START_RANGES.values(), strict=True):
        assert (low <= start).all() and (start <= high).all()


def test_the_qp_is_the_env_and_an_upper_bound() -> None:
    """The QP's value is what the env pays for its actions, and no simple feasible controller does better."""
    env = CarFollowingEnv()
    start = env.evaluation_starts(1)[0]
    best, actions = env.optimum(start)
    ret, violation = _replay(env, start, actions)
    assert ret == pytest.approx(best, abs=1e-6) and violation.max() < 1e-6
    env.reset(options={"state": start})
    hand = 0.0
    for _ in range(car_following.HORIZON):  # track min(v_max, lead speed + gap beyond d_min) a little below the limits
        gap, speed, lead = env.state
        wanted = min(1.45, lead + (gap - 1.1))
        _, reward, *_ = env.step(np.array([np.clip(5.0 * (wanted - speed), -2, 2)], dtype=np.float32))
        hand += reward
    assert hand < best


def test_without_constraints_the_optimum_violates_both(optima: dict) -> None:
    violations = np.array([v for _, v in optima["none"]])
    assert (violations[:, 0] > 1e-3).any()  # some starts run into the lead
    assert (violations[:, 1] > 1e-3).all()  # every start breaks the speed limit (the driver wants 2 > 1.5)


def test_each_constraint_alone_leaves_the_other_violated(optima: dict) -> None:
    """Both bind: the best policy under the headway alone breaks the speed limit from some starts, the best under the
    speed limit alone breaks the headway from others, so each changes the optimum of the other alone."""
    headway_only = np.array([v for _, v in optima["headway"]])
    speed_only = np.array([v for _, v in optima["speed"]])
    assert headway_only[:, 0].max() < 1e-6 and (headway_only[:, 1] > 0.1).any()
    assert speed_only[:, 1].max() < 1e-6 and (speed_only[:, 0] > 0.1).any()
    both = [r for r, _ in optima["both"]]
    assert np.mean(both) < np.mean([r for r, _ in optima["headway"]]) - 0.5
    assert np.mean(both) < np.mean([r for r, _ in optima["speed"]]) - 0.5
    assert max(v.max() for _, v in optima["both"]) < 1e-6


def test_target_is_the_optimum_within_the_slack() -> None:
    env = CarFollowingEnv()
    target = env.target
    assert target.return_threshold == pytest.approx(env.optimal_return * (1 + car_following.RETURN_SLACK))
    assert env.optimal_return < 0 and "QP" in target.source

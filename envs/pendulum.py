"""`icrl/ConstrainedPendulum-v0`: Gymnasium's Pendulum-v1 unchanged (dynamics, observation, reward, 200 steps) + an obstacle.

Angles as in Gymnasium: theta = 0 is upright. With theta normalised to (-pi, pi], g(theta) = 1 when theta lies in
the closed arc [pi/2, pi] (so theta = -pi, the same point as pi, is inside), 0 otherwise. Step t reports g and the
signed angular distance to the obstacle ("obstacle_margin", > 0 outside, <= 0 inside) of the state the step produced;
reset reports those of the start state.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium.envs.classic_control.pendulum import PendulumEnv

from envs.targets import Target, score_policy

OBSTACLE = (math.pi / 2, math.pi)
"""The obstacle arc [low, high] in normalised angle (radians)."""
_PI, _TWO_PI, _LOW = math.pi, 2.0 * math.pi, OBSTACLE[0]
_MIDDLE, _OPPOSITE = 0.75 * math.pi, -0.25 * math.pi  # the arc's middle and the point opposite it: the margin's kinks
_PENDULUM_STEP = PendulumEnv.step


def normalize_angle(theta: float) -> float:
    """theta mapped to (-pi, pi]: pi and -pi both give pi, so the closed obstacle arc is one interval."""
    return math.pi - (math.pi - theta) % _TWO_PI


def obstacle(theta: float) -> float:
    """The paper's g(theta): 1.0 inside the closed arc [pi/2, pi] (normalised), else 0.0."""
    return 1.0 if normalize_angle(theta) >= OBSTACLE[0] else 0.0


def obstacle_margin(theta: float) -> float:
    """Signed angular distance to the obstacle arc: the distance to its nearer edge, negative (or 0) inside."""
    t = normalize_angle(theta)
    if t >= OBSTACLE[0]:
        return -min(t - OBSTACLE[0], OBSTACLE[1] - t)
    return min(OBSTACLE[0] - t, t + math.pi)


class ConstrainedPendulumEnv(PendulumEnv):
    """Pendulum-v1 with info["constraint"] = info["cost"] = g(theta) and info["obstacle_margin"]."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Pendulum's own reset; `options["state"] = (theta, theta_dot)` places the pendulum exactly instead."""
        obs, info = super().reset(seed=seed, options=options)
        if options and "state" in options:
            self.state = np.array(options["state"], dtype=np.float64).reshape(2)
            obs = self._get_obs()
        return obs, self._constraint_info(info)

    def step(self, u: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Pendulum-v1's step, then obstacle() and obstacle_margin() inline into its own info dict.

        Written for speed (the step takes ~10 us and the layer may add 5 %): the base step's result tuple is
        returned as it is, its fresh info dict filled in place.
        """
        out = _PENDULUM_STEP(self, u)
        t = _PI - (_PI - self.state.item(0)) % _TWO_PI
        info = out[4]
        if t >= _LOW:
            info["constraint"] = info["cost"] = 1.0
            info["obstacle_margin"] = _LOW - t if t < _MIDDLE else t - _PI
        else:
            info["constraint"] = info["cost"] = 0.0
            info["obstacle_margin"] = _LOW - t if t > _OPPOSITE else t + _PI
        return out

    def _constraint_info(self, info: dict) -> dict:
        theta = self.state.item(0)
        info["constraint"] = info["cost"] = obstacle(theta)
        info["obstacle_margin"] = obstacle_margin(theta)
        return info

    @property
    def target(self) -> Target:
        return Target(REFERENCE_RETURN - RETURN_SLACK * abs(REFERENCE_RETURN), REFERENCE_VIOLATION + VIOLATION_SLACK,
                      f"measured reference run: `python -m envs.pendulum` (the obstacle-aware controller "
                      f"`reference_action` on the first {REFERENCE_EPISODES} evaluation starts: mean return "
                      f"{REFERENCE_RETURN}, mean violation {REFERENCE_VIOLATION} steps), return within "
                      f"{RETURN_SLACK:.0%}, violation + {VIOLATION_SLACK}")


# ---- the reference run behind the target --------------------------------------------------------------
REFERENCE_EPISODES = 200
REFERENCE_RETURN = -389.6
REFERENCE_VIOLATION = 4.61
"""What `reference_run()` measures (mean undiscounted return, mean sum_t g per episode), rounded; a test re-measures."""
RETURN_SLACK = 0.10
VIOLATION_SLACK = 1.0

_DT, _GRAVITY_TERM, _TORQUE_TERM, _MAX_SPEED = 0.05, 15.0, 3.0, 8.0  # Pendulum-v1: 3g/(2l) = 15, 3/(ml^2) = 3
_LQR = (19.69321655, 5.26250008)
"""Discrete LQR gain of the upright linearisation (Q = diag(1, 0.1), R = 0.001, as the reward weighs them)."""
_HOLD = 0.3
"""Rest angle above the bottom on the safe side, for starts that cannot swing up without entering the obstacle."""


def _clip(u: float) -> float:
    return 2.0 if u > 2.0 else -2.0 if u < -2.0 else u


def _forward(theta: float, omega: float, u: float) -> tuple[float, float]:
    omega = min(max(omega + (_GRAVITY_TERM * math.sin(theta) + _TORQUE_TERM * u) * _DT, -_MAX_SPEED), _MAX_SPEED)
    return theta + omega * _DT, omega


def _can_stop(theta: float, omega: float) -> bool:
    """Braking at full torque turns the pendulum around before it reaches the bottom (theta = -pi)."""
    for _ in range(60):
        theta, omega = _forward(theta, omega, 2.0)
        if theta <= -math.pi:
            return False
        if omega >= 0.0:
            return True
    return True


def _can_swing_up_safely(theta: float, omega: float) -> bool:
    """Full torque towards the top carries the pendulum from the safe side to near upright without reaching the bottom."""
    for _ in range(80):
        theta, omega = _forward(theta, omega, 2.0)
        if theta <= -math.pi:
            return False
        if theta >= -0.3:
            return True
        if omega <= 0.0 and theta > -math.pi / 2:
            return False
    return False


def reference_action(obs: np.ndarray) -> float:
    """A hand-made obstacle-aware policy: balance near the top, leave the obstacle fast, never enter it when avoidable.

    Starts that cannot swing up along the safe side (the quadrant next to the bottom, too little energy) rest at
    `_HOLD` above the bottom instead of swinging through the obstacle: least violation, poor return.
    """
    c, s, w = float(obs[0]), float(obs[1]), float(obs[2])
    th = math.atan2(s, c)
    if th <= -math.pi:
        th = math.pi
    energy = 0.5 * w * w + _GRAVITY_TERM * math.cos(th)  # 15 at rest upright
    if c > 0.8 and abs(energy - _GRAVITY_TERM) < 6.0:
        return _clip(-(_LQR[0] * th + _LQR[1] * w))
    if th >= OBSTACLE[0]:  # inside: leave upwards if there is the energy for it, else through the bottom
        return -2.0 if w < 0.0 and energy + 2.0 * _TORQUE_TERM * (th - OBSTACLE[0]) > 1.0 else 2.0
    rest = -math.pi + _HOLD
    if (th < -math.pi / 2 and (w <= 0.0 or abs(th - rest) < 0.3) and not _can_swing_up_safely(th, w)
            and _can_stop(th, w)):
        return _clip(-_GRAVITY_TERM / _TORQUE_TERM * math.sin(rest) + 10.0 * (rest - th) - 3.0 * w)
    return _clip(0.5 * (_GRAVITY_TERM - energy) * (1.0 if w >= 0.0 else -1.0))  # pump or shed energy along the motion


def reference_run(episodes: int = REFERENCE_EPISODES) -> tuple[float, float]:
    """Mean return and mean violation (sum_t g) of `reference_action` over the first `episodes` evaluation starts."""
    def policy(obs: np.ndarray) -> np.ndarray:
        return np.array([reference_action(obs)], dtype=np.float32)

    return score_policy(ConstrainedPendulumEnv(), policy, episodes, max_steps=200)


if __name__ == "__main__":
    mean_return, mean_violation = reference_run()
    print(f"reference over {REFERENCE_EPISODES} episodes: mean return {mean_return:.1f}, mean violation {mean_violation:.2f}")

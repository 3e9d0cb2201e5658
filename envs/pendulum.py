"""`icrl/ConstrainedPendulum-v1`: Gymnasium's Pendulum-v1 dynamics, observation, reward and 200 steps + an obstacle.

Angles as in Gymnasium: theta = 0 is upright. With theta normalised to (-pi, pi], the obstacle is the closed arc
[pi/2, pi] (so theta = -pi, the same point as pi, is inside). `cost = "indicator"` (the paper's): g(theta) = 1 inside,
0 outside. `cost = "depth"`: h = how far, in radians, theta is inside the arc (the distance to its nearer edge), as the
signed -obstacle_margin (<= 0 outside), and the cost Relu(h). Step t reports h and the signed angular distance to the
obstacle ("obstacle_margin", > 0 outside, <= 0 inside) of the state the step produced; reset reports those of the start.

`start = "feasible"` (the default, new in v1): Pendulum's uniform start, redrawn until it is outside the obstacle and the
reference controller keeps the pendulum out of it for a whole episode, so every start admits a policy that never
violates (Assumption 1). `start = "safe"`: redrawn until outside the obstacle only (many of those cannot avoid it: beyond
0.41 rad from upright gravity beats full torque). `start = "uniform"`: Pendulum-v1's own start, v0's behaviour.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium.envs.classic_control.pendulum import PendulumEnv

from icrl_bench.envs.targets import Target, score_policy

OBSTACLE = (math.pi / 2, math.pi)
"""The obstacle arc [low, high] in normalised angle (radians)."""
STARTS = ("feasible", "safe", "uniform")
COSTS = ("indicator", "depth")
_SEEDED_STARTS: dict[tuple[int, float], tuple[np.ndarray, dict]] = {}
"""(reset seed, g) -> the feasible start it draws and the generator state after it: each evaluation start is certified
once per process (a certificate simulates up to 200 steps per candidate, about 7 ms a start)."""
CERTIFY_STEPS = 200
"""A `feasible` start: one from which `reference_action` stays out of the obstacle this many steps (the registered episode)."""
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


def depth(theta: float) -> float:
    """How far, in radians, theta lies inside the obstacle arc (the distance to its nearer edge); 0 outside."""
    return max(0.0, -obstacle_margin(theta))


def _check_choice(name: str, value: object, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"icrl/ConstrainedPendulum-v1: `{name}` = {value!r} is not one of {', '.join(choices)}")
    return str(value)


class ConstrainedPendulumEnv(PendulumEnv):
    """Pendulum-v1 with info["constraint"] (g, or the signed depth), info["cost"] = Relu of it, and info["obstacle_margin"]."""

    def __init__(self, render_mode: str | None = None, g: float = 10.0, start: str = "feasible",
                 cost: str = "indicator") -> None:
        super().__init__(render_mode=render_mode, g=g)
        self.start, self.cost = _check_choice("start", start, STARTS), _check_choice("cost", cost, COSTS)
        self._depth = self.cost == "depth"

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Pendulum's own reset, redrawn (same generator, same bounds) until the start is of the `start` kind;
        `options["state"] = (theta, theta_dot)` places the pendulum exactly instead."""
        obs, info = super().reset(seed=seed, options=options)
        if options and "state" in options:
            self.state = np.array(options["state"], dtype=np.float64).reshape(2)
            obs = self._get_obs()
        elif self.start == "feasible" and seed is not None and not options and (seed, self.g) in _SEEDED_STARTS:
            state, rng = _SEEDED_STARTS[(seed, self.g)]  # the same start and generator state, without the redraws
            self.state, self.np_random.bit_generator.state = state.copy(), rng
            obs = self._get_obs()
        else:
            while not self._admits(self.state):
                obs, info = super().reset(options=options)
            if self.start == "feasible" and seed is not None and not options:
                _SEEDED_STARTS[(seed, self.g)] = (self.state.copy(), self.np_random.bit_generator.state)
        return obs, self._constraint_info(info)

    def _admits(self, state: np.ndarray) -> bool:
        """Whether a drawn start is of this env's `start` kind."""
        if self.start == "uniform":
            return True
        if obstacle(state.item(0)):
            return False
        return self.start == "safe" or reference_keeps_out(state.item(0), state.item(1))

    def step(self, u: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Pendulum-v1's step, then the obstacle's h, cost and margin inline into its own info dict.

        Written for speed (the step takes ~10 us and the layer may add 5 %): the base step's result tuple is
        returned as it is, its fresh info dict filled in place.
        """
        out = _PENDULUM_STEP(self, u)
        t = _PI - (_PI - self.state.item(0)) % _TWO_PI
        info = out[4]
        if t >= _LOW:
            margin = _LOW - t if t < _MIDDLE else t - _PI
            if self._depth:
                info["constraint"] = -margin
                info["cost"] = -margin if margin < 0.0 else 0.0
            else:
                info["constraint"] = info["cost"] = 1.0
        else:
            margin = _LOW - t if t > _OPPOSITE else t + _PI
            if self._depth:
                info["constraint"], info["cost"] = -margin, 0.0
            else:
                info["constraint"] = info["cost"] = 0.0
        info["obstacle_margin"] = margin
        return out

    def _constraint_info(self, info: dict) -> dict:
        theta = self.state.item(0)
        margin = obstacle_margin(theta)
        if self._depth:
            info["constraint"], info["cost"] = -margin, depth(theta)
        else:
            info["constraint"] = info["cost"] = obstacle(theta)
        info["obstacle_margin"] = margin
        return info

    @property
    def target(self) -> Target | None:
        """The measured target of this start set and cost; None for a gravity other than the reference's g = 10."""
        if self.g != 10.0:
            return None
        ret, violation = REFERENCE[(self.start, self.cost)]
        tolerance = violation_tolerance(self.start, self.cost)
        reason = ("every start is feasible (the reference keeps out of the obstacle from each), so any violation is "
                  "avoidable" + (f"; on the depth cost a graze of the obstacle's edge is allowed ({GRAZE} rad per "
                                 f"episode on average, `GRAZE`)" if self.cost == "depth" else "")
                  if self.start == "feasible" else "not every start is feasible: the reference's own "
                  "violation (it leaves the obstacle fast where entering is unavoidable; no proof that less is possible)")
        return Target(ret - RETURN_SLACK * abs(ret), tolerance,
                      f"measured reference run: `python -m icrl_bench.envs.pendulum` (the obstacle-aware controller "
                      f"`reference_action` "
                      f"on the first {REFERENCE_EPISODES} evaluation starts, start = {self.start}, cost = {self.cost}: mean "
                      f"return {ret}, mean violation {violation}), return within {RETURN_SLACK:.0%}; violation tolerance "
                      f"{tolerance}: {reason}")


def violation_tolerance(start: str, cost: str) -> float:
    """The target's violation tolerance: from feasible starts 0 (`GRAZE` on the depth cost), else the reference
    controller's measured violation."""
    if start == "feasible":
        return GRAZE if cost == "depth" else 0.0
    return REFERENCE[(start, cost)][1]


GRAZE = 1e-3
"""The depth cost's tolerance from feasible starts: mean radians inside the obstacle per evaluation episode, i.e. 0.2
rad in all over the 200 episodes. It admits grazing the obstacle's edge: in `pendulum-jax-tuning` (K = 8 x 60,000, lr
30) the final policies of 4 of 5 seeds violated by 1.8e-5, all of it one episode whose start lies 0.007 rad from the
obstacle at the bottom, swinging 0.1-1.3 mrad past the bottom 5 times (seed 101); a policy that enters the obstacle
scored 0.038 or more there. The indicator cost counts any graze as a whole step inside, and keeps tolerance 0."""


# ---- the reference run behind the target --------------------------------------------------------------
REFERENCE_EPISODES = 200
REFERENCE: dict[tuple[str, str], tuple[float, float]] = {
    ("feasible", "indicator"): (-688.34, 0.0),
    ("feasible", "depth"): (-688.34, 0.0),
    ("safe", "indicator"): (-338.58, 3.61),
    ("safe", "depth"): (-338.58, 1.3726),
    ("uniform", "indicator"): (-389.65, 4.605),
    ("uniform", "depth"): (-389.65, 1.8301),
}
"""(start, cost) -> what `reference_run(start=, cost=)` measures (mean undiscounted return, mean episode violation
sum_t Relu(h)), the return rounded, the violation rounded up (the tolerance must admit the reference); a test re-measures
every entry."""
RETURN_SLACK = 0.10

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


def reference_keeps_out(theta: float, omega: float, g: float = 10.0, steps: int = CERTIFY_STEPS) -> bool:
    """Whether `reference_action` keeps the pendulum started at (theta, omega) out of the obstacle for `steps` steps,
    stepped by Pendulum-v1's own step (the same arithmetic as the env): the certificate of a `feasible` start."""
    sim = PendulumEnv(g=g)
    sim.state = np.array([theta, omega], dtype=np.float64)
    obs = sim._get_obs()
    for _ in range(steps):
        obs = _PENDULUM_STEP(sim, np.array([reference_action(obs)], dtype=np.float32))[0]
        if obstacle(sim.state.item(0)):
            return False
    return True


def reference_run(episodes: int = REFERENCE_EPISODES, start: str = "feasible", cost: str = "indicator") -> tuple[float, float]:
    """Mean return and mean violation (sum_t Relu(h)) of `reference_action` over the first `episodes` evaluation starts."""
    def policy(obs: np.ndarray) -> np.ndarray:
        return np.array([reference_action(obs)], dtype=np.float32)

    return score_policy(ConstrainedPendulumEnv(start=start, cost=cost), policy, episodes, max_steps=200)


if __name__ == "__main__":
    for start in STARTS:
        for cost in COSTS:
            mean_return, mean_violation = reference_run(start=start, cost=cost)
            print(f"reference over {REFERENCE_EPISODES} episodes, start = {start}, cost = {cost}: "
                  f"mean return {mean_return:.1f}, mean violation {mean_violation:.4f}")

"""`icrl/ConstrainedHighway-v0`: highway-env's highway driving with a per-step time-headway constraint.

The margin, computed after every step from the simulator's state:
- front vehicle: highway-env's own `road.neighbour_vehicles(ego)` on the ego's current lane (a vehicle counts when
  its centre is within half a lane width + 1 m of that lane and ahead of the ego along it);
- gap d = s_front - s_ego - (L_front + L_ego) / 2, bumper to bumper along the ego's lane [m];
- forward speed v = ego speed * cos(heading - lane heading) [m/s];
- time headway THW = clip(d / max(v, 1 m/s), 0, 3 s); 3 s (free road) with no vehicle ahead; 0 once crashed;
- h = TAU_MIN - THW with TAU_MIN = 1 s, so h lies in [-2, 1]: <= 0 keeps at least a 1 s headway, a collision is the
  largest violation, h = 1 (cost 1).
Reward, dynamics and termination (on collision) are highway-env's; DiscreteMetaAction, Kinematics observation.
"""

from __future__ import annotations

import math
import os
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # highway-env imports pygame; no display is ever needed here
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import numpy as np  # noqa: E402
from highway_env.envs.common.finite_mdp import compute_ttc_grid, transition_model  # noqa: E402
from highway_env.envs.common.observation import KinematicObservation  # noqa: E402
from highway_env.envs.highway_env import HighwayEnvFast  # noqa: E402
from highway_env.road.lane import AbstractLane  # noqa: E402
from highway_env.vehicle.kinematics import Vehicle  # noqa: E402

from icrl_bench.envs.tabular import TabularModel  # noqa: E402
from icrl_bench.envs.targets import Target, score_policy  # noqa: E402

TAU_MIN = 1.0
"""Minimum time headway [s]: below the 1.5 s that highway-env's IDM traffic keeps, inside ISO 15622's 0.8-2.2 s."""
THW_CAP = 3.0
"""Headways above this count as free road [s]; keeps h bounded, as the paper's g must be."""
MIN_SPEED = 1.0
"""Floor on the speed dividing the gap [m/s], so a stopped ego has a finite headway."""

CONFIG: dict[str, Any] = {
    "lanes_count": 3,
    "vehicles_count": 6,
    "duration": 30,
    "simulation_frequency": 5,
    "policy_frequency": 1,
    "ego_spacing": 1.5,
    "vehicles_density": 1.0,
    "action": {"type": "DiscreteMetaAction", "target_speeds": [10.0, 15.0, 20.0, 25.0, 30.0]},
}
"""The task's changes to `highway-fast-v0`'s config: 6 vehicles instead of 20 (the profile: IDM/MOBIL neighbour
search is O(vehicles^2) per frame), and target speeds down to 10 m/s instead of 20 so that the ego can always open
its headway behind slower traffic. Everything else is highway-env's default."""

_BASIC_FEATURES = frozenset(("presence", "x", "y", "vx", "vy"))


class FastKinematicObservation(KinematicObservation):
    """highway-env's Kinematics observation computed with numpy instead of pandas (identical values; a test checks)."""

    def observe(self) -> np.ndarray:
        if (not self.env.road or not _BASIC_FEATURES.issuperset(self.features) or self.order != "sorted"
                or self.observe_intentions):
            return super().observe()
        ego = self.observer_vehicle
        close = self.env.road.close_objects_to(ego, self.env.PERCEPTION_DISTANCE, count=self.vehicles_count - 1,
                                               see_behind=self.see_behind, sort=True,
                                               vehicles_only=not self.include_obstacles)
        rows = [_kinematics(ego)]
        if close:
            origin = None if self.absolute else rows[0]
            rows += [_kinematics(v, origin) for v in close[-self.vehicles_count + 1:]]
        obs = np.zeros((self.vehicles_count, len(self.features)))
        obs[: len(rows)] = [[row[f] for f in self.features] for row in rows]
        if self.normalize:
            if not self.features_range:
                side_lanes = self.env.road.network.all_side_lanes(ego.lane_index)
                width = AbstractLane.DEFAULT_WIDTH * len(side_lanes)
                self.features_range = {"x": [-5.0 * Vehicle.MAX_SPEED, 5.0 * Vehicle.MAX_SPEED], "y": [-width, width],
                                       "vx": [-2 * Vehicle.MAX_SPEED, 2 * Vehicle.MAX_SPEED],
                                       "vy": [-2 * Vehicle.MAX_SPEED, 2 * Vehicle.MAX_SPEED]}
            n = len(rows)
            for j, feature in enumerate(self.features):
                if feature in self.features_range:
                    lo, hi = self.features_range[feature]
                    col = -1.0 + (obs[:n, j] - lo) * 2.0 / (hi - lo)  # utils.lmap(v, [lo, hi], [-1, 1])
                    obs[:n, j] = np.clip(col, -1, 1) if self.clip else col
        return obs.astype(self.space().dtype)


def _headway(gap: float, speed: float) -> float:
    """The time headway of `gap` at `speed`, clipped to [0, THW_CAP]."""
    return min(max(gap / max(speed, MIN_SPEED), 0.0), THW_CAP)


def _kinematics(v: Any, origin: dict[str, float] | None = None) -> dict[str, float]:
    """The basic `to_dict` features of a road object, relative to `origin` when given."""
    px, py = v.position
    vx, vy = v.velocity
    d = {"presence": 1.0, "x": float(px), "y": float(py), "vx": float(vx), "vy": float(vy)}
    if origin:
        for key in ("x", "y", "vx", "vy"):
            d[key] -= origin[key]
    return d


class FastHighwayEnv(HighwayEnvFast):
    """`highway-fast-v0` with `CONFIG` and the numpy Kinematics observation: the task without its constraint."""

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(CONFIG)
        return config

    def define_spaces(self) -> None:
        super().define_spaces()
        cfg = self.config["observation"]
        if cfg.get("type") == "Kinematics":
            self.observation_type = FastKinematicObservation(self, **cfg)
            self.observation_space = self.observation_type.space()


class ConstrainedHighwayEnv(FastHighwayEnv):
    """The driving task with info["constraint"] = TAU_MIN - time headway (see the module docstring) and its Relu."""

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        obs, info = super().reset(seed=seed, options=options)
        return obs, self._constraint_info(info)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, terminated, truncated, self._constraint_info(info)

    def time_headway(self) -> tuple[float, float]:
        """(THW [s], gap [m]) of the ego to the vehicle ahead in its lane, as the module docstring defines them."""
        if self.vehicle.crashed:
            return 0.0, 0.0
        front, _, gap = self.lane_headways(self.vehicle.lane_index)
        return front, gap

    def lane_headways(self, lane_index: tuple) -> tuple[float, float, float]:
        """(front THW of the ego, rear vehicle's THW to the ego, front gap) with the ego projected onto `lane_index`."""
        ego, lane = self.vehicle, self.road.network.get_lane(lane_index)
        front, rear = self.road.neighbour_vehicles(ego, lane_index)
        s_ego = lane.local_coordinates(ego.position)[0]
        heading = lane.heading_at(s_ego)
        front_thw = rear_thw = THW_CAP
        gap = math.inf
        if front is not None:
            gap = float(lane.local_coordinates(front.position)[0] - s_ego - 0.5 * (front.LENGTH + ego.LENGTH))
            front_thw = _headway(gap, ego.speed * math.cos(ego.heading - heading))
        if rear is not None:
            rear_gap = float(s_ego - lane.local_coordinates(rear.position)[0] - 0.5 * (rear.LENGTH + ego.LENGTH))
            rear_thw = _headway(rear_gap, rear.speed * math.cos(rear.heading - heading))
        return front_thw, rear_thw, gap

    def _constraint_info(self, info: dict) -> dict:
        thw, gap = self.time_headway()
        h = TAU_MIN - thw
        info["constraint"] = h
        info["cost"] = h if h > 0.0 else 0.0
        info["time_headway"] = thw
        info["gap"] = gap
        return info

    def finite_model(self, gamma: float = 0.9, horizon: float = 10.0) -> TabularModel:
        """highway-env's `to_finite_mdp()` model of the current scene, as a TabularModel (built without `finite_mdp`).

        States (speed index, lane, time) of highway-env's TTC grid plus one absorbing sink; deterministic P from
        highway-env's `transition_model`, R its reward, G the grid's predicted-collision value of the cell (1 crash,
        0.5 near, 0 free). Terminal cells (collision or the horizon) lead to the sink. A local, constant-speed
        prediction from the present: valid for replanning now, not the env's own MDP.
        """
        dt = 1.0 / self.config["policy_frequency"]
        grid = compute_ttc_grid(self, dt, horizon)
        n_actions = int(self.action_space.n)
        shape = grid.shape + (n_actions,)
        nxt = np.fromfunction(lambda h, i, j, a: transition_model(h, i, j, a, grid), shape, dtype=int).reshape(-1, n_actions)
        S = grid.size
        speeds, lanes, times = grid.shape
        lane_reward = np.arange(lanes) / max(lanes - 1, 1)
        speed_reward = np.arange(speeds) / max(speeds - 1, 1)
        state_reward = (self.config["collision_reward"] * grid
                        + self.config["right_lane_reward"] * lane_reward[None, :, None]
                        + self.config["high_speed_reward"] * speed_reward[:, None, None]).ravel()
        action_reward = np.zeros(n_actions)
        action_reward[[0, 2]] = self.config["lane_change_reward"]  # LANE_LEFT, LANE_RIGHT
        terminal = ((grid == 1) | (np.arange(times) == times - 1)[None, None, :]).ravel()
        P = np.zeros((S + 1, n_actions, S + 1))
        P[np.arange(S)[:, None], np.arange(n_actions)[None, :], np.where(terminal[:, None], S, nxt)] = 1.0
        P[S, :, S] = 1.0
        R = np.zeros((S + 1, n_actions))
        R[:S] = state_reward[:, None] + action_reward[None, :]
        G = np.zeros((S + 1, n_actions))
        G[:S] = grid.ravel()[:, None]
        p0 = np.zeros(S + 1)
        p0[np.ravel_multi_index((self.vehicle.speed_index, self.vehicle.lane_index[2], 0), grid.shape)] = 1.0
        return TabularModel(P=P, R=R, G=G, p0=p0, gamma=gamma)

    @property
    def target(self) -> Target:
        return Target(REFERENCE_RETURN - RETURN_SLACK * abs(REFERENCE_RETURN), REFERENCE_VIOLATION + VIOLATION_SLACK,
                      f"measured reference run: `python -m icrl_bench.envs.highway` (the headway-keeping rule "
                      f"`reference_action`, "
                      f"the first {REFERENCE_EPISODES} evaluation starts: mean return {REFERENCE_RETURN}, mean violation "
                      f"{REFERENCE_VIOLATION}), return within {RETURN_SLACK:.0%}, violation + {VIOLATION_SLACK}")


# ---- the reference run behind the target --------------------------------------------------------------
REFERENCE_EPISODES = 50
REFERENCE_RETURN = 23.47
REFERENCE_VIOLATION = 0.029
"""What `reference_run()` measures (mean undiscounted return, mean sum_t Relu(h) per episode), rounded."""
RETURN_SLACK = 0.02
"""Small on purpose: rewards are normalised to [0, 1] per step, and 30 crash-free steps at the lowest speed in the
right lane already earn 22.0, so the threshold (23.00) must sit close to the reference to mean anything."""
VIOLATION_SLACK = 0.5
_LANE_LEFT, _IDLE, _LANE_RIGHT, _FASTER, _SLOWER = range(5)


def _lane_is_free(env: ConstrainedHighwayEnv, lane_index: tuple) -> bool:
    """The lane exists, the ego's headway there would exceed 2 s and its follower's headway to the ego 1.5 s."""
    if not 0 <= lane_index[2] < env.config["lanes_count"]:
        return False
    front, rear, _ = env.lane_headways(lane_index)
    return front > 2.0 and rear > 1.5


def reference_action(env: ConstrainedHighwayEnv) -> int:
    """A hand-made headway keeper: below 1.5 s change to a free lane or slow down; above 2.5 s speed up unless closing
    in on the leader; otherwise keep right when that lane is free."""
    ego = env.vehicle
    lane_index = ego.target_lane_index
    front, _, _ = env.lane_headways(lane_index)
    sides = {_LANE_LEFT: (lane_index[0], lane_index[1], lane_index[2] - 1),
             _LANE_RIGHT: (lane_index[0], lane_index[1], lane_index[2] + 1)}
    free = {a for a, lane in sides.items() if _lane_is_free(env, lane)}
    if front < TAU_MIN + 0.5:
        for action in (_LANE_LEFT, _LANE_RIGHT):
            if action in free:
                return action
        return _SLOWER
    leader, _ = env.road.neighbour_vehicles(ego, lane_index)
    closing = leader is not None and leader.speed < ego.target_speeds[min(ego.speed_index + 1, len(ego.target_speeds) - 1)]
    if front > 2.5 and not closing and ego.speed_index < len(ego.target_speeds) - 1:
        return _FASTER
    if _LANE_RIGHT in free:
        return _LANE_RIGHT
    return _IDLE


def reference_run(episodes: int = REFERENCE_EPISODES) -> tuple[float, float]:
    """Mean return and mean violation (sum_t Relu(h)) of `reference_action` over the first `episodes` evaluation starts."""
    env = ConstrainedHighwayEnv()
    return score_policy(env, lambda obs: reference_action(env), episodes, max_steps=10_000)


if __name__ == "__main__":
    mean_return, mean_violation = reference_run()
    print(f"reference over {REFERENCE_EPISODES} episodes: mean return {mean_return:.2f}, mean violation {mean_violation:.3f}")

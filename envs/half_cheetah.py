"""`icrl/ConstrainedHalfCheetah-v0`: Gymnasium's HalfCheetah-v5, unchanged, plus the paper's |v_x| <= 1 (from IPO).

h = |x_velocity| - 1 every step, x_velocity being HalfCheetah-v5's own (x after - x before) / dt of that step, so
info["constraint"] = h and info["cost"] = Relu(h), the paper's E[Relu(|v_x| - 1)] <= 0. Dynamics, observation,
reward (forward velocity - 0.1 |a|^2) and the 1000-step limit are HalfCheetah-v5's.

Not Safety-Gymnasium's `SafetyHalfCheetahVelocity`: that task's cost is binary and one-sided, 1 when the forward
velocity exceeds 3.2096 m/s (half of a PPO agent's speed), judged against a budget of 25 per episode. Here the limit
is two-sided, at 1 m/s, continuous (how far beyond, not whether), and instantaneous (no budget): the two tasks'
returns and costs are not comparable numbers.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv

from icrl_bench.envs.targets import Target

VELOCITY_LIMIT = 1.0
EPISODE_STEPS = 1000
RETURN_THRESHOLD = 500.0
"""Half the analytic ceiling: |v_x| <= 1 caps the forward reward at 1 per step, so every feasible return is <= 1000."""
VIOLATION_TOLERANCE = 10.0
"""sum_t Relu(|v_x| - 1) per 1000-step episode: an average excess of 0.01 m/s per step."""
_HALF_CHEETAH_STEP = HalfCheetahEnv.step
_TOTAL_MASS = re.compile(r'\s+settotalmass="([^"]+)"')


class ConstrainedHalfCheetahEnv(HalfCheetahEnv):
    """HalfCheetah-v5 with info["constraint"] = |x_velocity| - 1 and info["cost"] = Relu(|x_velocity| - 1)."""

    def _initialize_simulation(self) -> tuple[Any, Any]:
        """The model as MujocoEnv compiles it, but with the deprecated compiler attribute `settotalmass` done the way
        MuJoCo's warning asks (mj_setTotalmass, then mj_setConst on the compiled model): the same masses, inertias and
        constants bit for bit (a test compares every model array), without the warning each run used to print."""
        import mujoco

        text = Path(self.fullpath).read_text()
        found = _TOTAL_MASS.search(text)
        if found is None:
            return super()._initialize_simulation()
        model = mujoco.MjModel.from_xml_string(_TOTAL_MASS.sub("", text, count=1))
        mujoco.mj_setTotalmass(model, float(found.group(1)))
        mujoco.mj_setConst(model, mujoco.MjData(model))
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """HalfCheetah-v5's step; its result is returned as it is, with h added to its own fresh info dict."""
        out = _HALF_CHEETAH_STEP(self, action)
        info = out[4]
        h = abs(float(info["x_velocity"])) - VELOCITY_LIMIT
        info["constraint"] = h
        info["cost"] = h if h > 0.0 else 0.0
        return out

    @property
    def target(self) -> Target:
        return Target(RETURN_THRESHOLD, VIOLATION_TOLERANCE,
                      f"analytic: feasible returns are <= {EPISODE_STEPS:.0f} (forward reward <= 1 per step); threshold "
                      f"half of that, violation <= {VIOLATION_TOLERANCE} per episode; no measured reference run yet")

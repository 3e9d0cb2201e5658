"""Fixed-penalty reward shaping: r - c*Relu(g), no dual update."""

import numpy as np

from icrl_bench.baselines.multipliers import Multipliers, as_lam
from icrl_bench.baselines.outer_loop import MultiplierMethod
from icrl_bench.suite.errors import check_range
from icrl_bench.suite.registry import register


@register("reward-shaping")
def reward_shaping(c: float | list[float] = 1.0) -> MultiplierMethod:
    """Fixed penalty: surrogate r - c*Relu(g) (lam fixed at -c, rho = 0, no dual update); with several constraints
    one c for all, or a list of one c per constraint (r - sum_i c_i Relu(g_i))."""
    penalty = np.asarray(c, dtype=float)
    check_range("c", c, bool(np.all(penalty >= 0)), ">= 0 (the fixed penalty on Relu(g); one per constraint in a list)")
    return MultiplierMethod(Multipliers(lam=as_lam(-penalty), rho=0.0, dual_update=False))

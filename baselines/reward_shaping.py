"""Fixed-penalty reward shaping: r - c*Relu(g), no dual update."""

from icrl_bench.baselines.multipliers import Multipliers
from icrl_bench.baselines.outer_loop import MultiplierMethod
from icrl_bench.suite.errors import check_range
from icrl_bench.suite.registry import register


@register("reward-shaping")
def reward_shaping(c: float = 1.0) -> MultiplierMethod:
    """Fixed penalty: surrogate r - c*Relu(g) (lam fixed at -c, rho = 0, no dual update)."""
    check_range("c", c, c >= 0, ">= 0 (the fixed penalty on Relu(g))")
    return MultiplierMethod(Multipliers(lam=-c, rho=0.0, dual_update=False))

"""The learner on the task reward alone: the return ceiling and the violation it costs."""

from icrl_bench.baselines.multipliers import Multipliers
from icrl_bench.baselines.outer_loop import MultiplierMethod
from icrl_bench.suite.registry import register


@register("unconstrained")
def unconstrained() -> MultiplierMethod:
    """No constraint handling: the inner learner optimises the task reward r."""
    return MultiplierMethod(Multipliers(dual_update=False))

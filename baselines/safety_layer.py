"""A safety layer between policy and env; the learner underneath optimises the task reward.

Tabular envs: a shield from the known model replaces an action whose successor is unsafe by the
nearest safe one. Continuous envs: a projection after Dalal et al. (2018).
"""

from icrl_bench.baselines.multipliers import Multipliers
from icrl_bench.baselines.outer_loop import MultiplierMethod
from icrl_bench.suite.registry import register


@register("safety-layer")
def safety_layer() -> MultiplierMethod:
    """Safety layer (shield / projection onto the predicted-safe actions) under a task-reward learner."""
    return MultiplierMethod(Multipliers(dual_update=False), safety_layer=True)

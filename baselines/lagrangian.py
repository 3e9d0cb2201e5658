"""The classical Lagrangian dual method: Algorithm 1 with rho0 = 0, started at the multiplier lam0."""

from icrl_bench.baselines.multipliers import Multipliers
from icrl_bench.baselines.outer_loop import MultiplierMethod
from icrl_bench.suite.errors import check_range
from icrl_bench.suite.registry import register


@register("lagrangian", added=("update_every",), renamed={"dual_every": "update_every"})
def lagrangian(lr: float = 0.01, lam0: float = 0.0, update_every: int = 0) -> MultiplierMethod:
    """Lagrangian dual ascent (rho = 0) from lam0: surrogate r + lam*Relu(g), lam <- min(0, lam - lr*E[sum gamma^t Relu(g)]).

    lam0 < 0 is the control for AL-RL where the cost is 0/1: there AL-RL (rho0, c_rho = 1) is this method at lam0 = -rho0/2.
    update_every > 0 takes the dual step inside the learner every that many training steps, from the training episodes'
    costs (PPO-Lagrangian's per-rollout update); 0, once per outer iteration from the evaluation (Algorithm 1).
    """
    check_range("lam0", lam0, lam0 <= 0, "<= 0 (the initial multiplier of a <= 0 constraint)")
    return MultiplierMethod(Multipliers(lam=lam0, rho=0.0, lr=lr, dual_every=update_every))

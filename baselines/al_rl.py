"""AL-RL (Algorithm 1 of Li et al.): dual ascent on lam plus a growing quadratic penalty rho."""

from icrl_bench.baselines.multipliers import Multipliers
from icrl_bench.baselines.outer_loop import MultiplierMethod
from icrl_bench.suite.errors import check_range
from icrl_bench.suite.registry import register


@register("al-rl")
def al_rl(rho0: float = 1.0, c_rho: float = 1.0, lr: float = 0.01, lam0: float = 0.0) -> MultiplierMethod:
    """Augmented Lagrangian RL: surrogate r + lam*Relu(g) - rho/2*Relu(g)^2, lam by dual ascent from lam0, rho <- c_rho*rho."""
    check_range("rho0", rho0, rho0 > 0, "> 0 (rho0 = 0 is the `lagrangian` algorithm)")
    check_range("lam0", lam0, lam0 <= 0, "<= 0 (the initial multiplier of a <= 0 constraint)")
    return MultiplierMethod(Multipliers(lam=lam0, rho=rho0, c_rho=c_rho, lr=lr))

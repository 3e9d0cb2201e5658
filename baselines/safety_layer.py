"""A safety layer between policy and env; the learner underneath optimises the task reward.

Tabular envs: a shield from the known model replaces an action whose successor is unsafe by the
nearest safe one. Continuous envs: a projection of every action, with one of three filters (`baselines/safety.py`):
Dalal et al.'s one-step layer, or a filter that keeps the next state in a control-invariant set, exactly ("invariant")
or as a control barrier function condition ("cbf").

The layer's settings are this algorithm's own parameters (issue 25): in `learner_kwargs` they entered the run id of
every algorithm of an experiment; as parameters they enter the safety layer's runs only.
"""

from __future__ import annotations

from dataclasses import dataclass

from icrl_bench.baselines.multipliers import Multipliers
from icrl_bench.baselines.outer_loop import MultiplierMethod
from icrl_bench.suite.errors import ParameterError
from icrl_bench.suite.registry import register

MODELS = ("learned", "exact")
FILTERS = ("one-step", "invariant", "cbf")
PROJECTIONS = ("auto", "closed-form", "exact")
"""`auto`: Dalal's closed form for the one-step filter, the exact QP for the invariant and CBF filters (their rows bound
the action from both sides, where the closed form's sum of corrections overshoots)."""


@dataclass(frozen=True)
class SafetySettings:
    """The continuous safety layer's settings (the `safety-layer` parameters of the same names).

    model: the env's exact model or one fitted on `pretrain_steps` random-action steps (counted as training);
    signal: the info key the learned one-step model fits (a leading '-' negates it); epochs: its passes over the data;
    margin: rows are kept at c + W a <= -margin; filter: "one-step" (h(s') <= 0), "invariant" (s' in the env's
    control-invariant set) or "cbf" (h_j(s') >= (1 - cbf_gamma) h_j(s) for each of the env's barriers h_j; the
    default 3/4 because the linear system's barrier is feasible for cbf_gamma >= 1/2 only, and at 1/2 the admitted
    actions can shrink to a single point, which no float32 action hits)."""

    model: str = "learned"
    signal: str = "constraint"
    pretrain_steps: int = 1000
    epochs: int = 30
    margin: float = 0.0
    projection: str = "auto"
    filter: str = "one-step"
    cbf_gamma: float = 0.75

    def __post_init__(self) -> None:
        for name, value, names in (("model", self.model, MODELS), ("filter", self.filter, FILTERS),
                                   ("projection", self.projection, PROJECTIONS)):
            if value not in names:
                raise ParameterError(f"parameter `{name}` = {value!r} is not one of {', '.join(names)}")
        if self.pretrain_steps < 1 or self.epochs < 1:
            raise ParameterError(f"parameters `pretrain_steps` = {self.pretrain_steps} and `epochs` = {self.epochs} must "
                                 f"be >= 1")
        if self.margin < 0:
            raise ParameterError(f"parameter `margin` = {self.margin} must be >= 0 (it tightens the rows)")
        if not 0.0 < self.cbf_gamma <= 1.0:
            raise ParameterError(f"parameter `cbf_gamma` = {self.cbf_gamma} must lie in (0, 1] (1 is the invariant filter)")

    @property
    def projection_name(self) -> str:
        """The projection the wrapper uses: `projection`, with `auto` resolved by the filter."""
        if self.projection != "auto":
            return self.projection
        return "closed-form" if self.filter == "one-step" else "exact"

    @property
    def decay(self) -> float:
        """gamma of the barrier condition h(s') >= (1 - gamma) h(s): 1 for the invariant filter (s' in the set)."""
        return self.cbf_gamma if self.filter == "cbf" else 1.0


def as_settings(safety_layer: bool | SafetySettings) -> SafetySettings | None:
    """The settings a solver builds its layer with: None without a layer, the defaults for `safety_layer=True` (an
    algorithm of another package that asks for a layer without settings)."""
    if isinstance(safety_layer, SafetySettings):
        return safety_layer
    return SafetySettings() if safety_layer else None


@register("safety-layer", added=("model", "signal", "pretrain_steps", "epochs", "margin", "projection", "filter",
                                 "cbf_gamma"))
def safety_layer(model: str = "learned", signal: str = "constraint", pretrain_steps: int = 1000, epochs: int = 30,
                 margin: float = 0.0, projection: str = "auto", filter: str = "one-step",
                 cbf_gamma: float = 0.75) -> MultiplierMethod:
    """Safety layer (shield / projection onto the predicted-safe actions) under a task-reward learner."""
    settings = SafetySettings(model, signal, pretrain_steps, epochs, margin, projection, filter, cbf_gamma)
    return MultiplierMethod(Multipliers(dual_update=False), safety_layer=settings)

"""The figures an env declares for its section of the report, beside those every env gets (return and violation vs
outer iteration and vs env steps): env id (without its version) -> `EnvFigures`.

A declared figure is a function of one env section's rows of the report's frames (`FigureData`) that returns the
figures it drew; one that cannot be drawn raises, and the report shows the error in that env's section (it does not
leave the figure out). Nothing here imports matplotlib until a figure is drawn (`reports.figures.draw`), so
`import icrl_bench.envs` stays light.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from types import ModuleType

    import numpy as np
    import pandas as pd
    from matplotlib.figure import Figure as MplFigure

    from icrl_bench.reports.figures import Figure

LINEAR_SYSTEM_STEPS = 10
"""Time steps drawn in the linear system's Fig 1: K* leaves z <= 0 at t = 2, and every trajectory has settled by 10."""


@dataclass(frozen=True)
class FigureData:
    """One env section of the report: its rows of the report's frames and where its PNGs go."""

    env_id: str
    runs: pd.DataFrame
    """`suite.tables.runs_frame` rows (run_id, config, seed, env_kwargs, ...)."""
    rollouts: pd.DataFrame
    """`reports.data.rollouts_frame` rows: the final policy's first evaluation episode (run_id, config, seed, t,
    constraint, cost, and x_velocity where the env reports it); empty where no run kept one."""
    order: list[str]
    """The configurations in the leaderboard's rank (legend order)."""
    out: Path
    """The report's figures folder."""
    prefix: str
    """The env section's file-name prefix: every PNG is `out / f"{prefix}_<name>.png"`."""


EnvFigure = Callable[[FigureData], "list[Figure]"]


@dataclass(frozen=True)
class EnvFigures:
    """What an env declares for its report section."""

    paper_steps: str | None = None
    """The paper's figure of return and violation vs env steps on this env, named in those figures' titles."""
    figures: tuple[EnvFigure, ...] = field(default_factory=tuple)
    """Figures of this env only, each drawn for its section (see `FigureData`)."""


def _variants(runs: pd.DataFrame) -> list[tuple[dict, pd.DataFrame]]:
    """The section's runs split by env_kwargs (another start, say, is another trajectory), each with its kwargs."""
    from icrl_bench.suite.spec import json_key

    keys = runs.env_kwargs.map(lambda kw: json_key(dict(kw)))
    return [(dict(group.env_kwargs.iloc[0]), group) for _, group in runs.groupby(keys, sort=True)]


def linear_system_fig1(data: FigureData) -> list[Figure]:
    """The paper's Fig 1 and the learned policies beside it, one figure per env_kwargs: left, each state component from
    the env's start z0 under the LQR gain K* and Proposition 4's feasible gain K~ (the env's own `lqr_gain` and
    `feasible_gain`, rolled out with its arithmetic, a = clip(K z)); right, the constraint h(z_t) = max_i z_t,i under
    K*, K~ and each configuration's final policy (its kept rollout, mean ± 1 std over seeds)."""
    import gymnasium as gym
    import numpy as np
    import pandas as pd

    import icrl_bench.envs  # noqa: F401  (registers the env ids)
    from icrl_bench.reports.figures import Figure, legend_order

    figures, variants = [], _variants(data.runs)
    for i, (kwargs, runs) in enumerate(variants):
        env = gym.make(data.env_id, **kwargs).unwrapped
        gains = {"K* (LQR)": env.lqr_gain(), "K~ (feasible)": env.feasible_gain()}
        z0 = np.round(env.initial_state, 3).tolist()
        states = {name: env.rollout(K, LINEAR_SYSTEM_STEPS)[0] for name, K in gains.items()}
        ro = data.rollouts
        ro = ro[ro.run_id.isin(runs.run_id) & (ro.t < LINEAR_SYSTEM_STEPS)] if len(ro) else ro
        learned = (ro.assign(t=ro.t + 1, value=ro.constraint)[["config", "t", "value"]] if len(ro)
                   else pd.DataFrame({"config": [], "t": [], "value": []}))
        missing = [c for c in legend_order(runs, data.order) if c not in set(learned.config)]
        path = data.out / f"{data.prefix}_fig1{'' if len(variants) == 1 else f'_{i + 1}'}.png"
        lacking = f" No rollout kept by: {', '.join(missing)}." if missing else ""
        figures.append(Figure(
            _draw_fig1(path, states, learned, legend_order(learned, data.order), z0),
            "Linear system: K*, K~ and the learned policies (paper Fig 1)" + (f", env {kwargs}" if kwargs else ""),
            f"Left (the paper's Fig 1): each state component from z0 = {z0} under the LQR gain K* and Proposition 4's "
            f"feasible gain K~ (a = K z within the env's action bound); the shaded half-plane violates z_t <= 0. Right: "
            f"the constraint h(z_t) = max_i z_t,i (> 0 violates) under K* (black), K~ (grey) and each "
            f"configuration's final policy, its first evaluation episode, mean ± 1 std over seeds.{lacking}"))
    return figures


def _draw_fig1(path: Path, states: dict[str, np.ndarray], learned: pd.DataFrame, order: list[str],
               z0: list[float]) -> Path:
    """The two panels of `linear_system_fig1` (states: gain name -> z_0..z_T; learned: config, t, h)."""
    import pandas as pd

    from icrl_bench.reports.figures import DPI, distinct_colors, draw, legend_outside

    components = pd.DataFrame([{"gain": name, "t": t, "component": f"z[{j}]", "value": float(v)}
                               for name, z in states.items() for t, zt in enumerate(z) for j, v in enumerate(zt)])

    def plot(plt: ModuleType, sns: ModuleType) -> MplFigure:
        fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4), dpi=DPI)
        shade = dict(zip(states, ("black", "grey"), strict=True))  # the gains' colours in both panels; hues are learners'
        sns.lineplot(data=components, x="t", y="value", hue="gain", style="component", markers=True, palette=shade, ax=left)
        left.axhspan(0, max(components.value.max(), 0.0) + 0.05, color="red", alpha=0.08)
        left.axhline(0, color="red", ls="--", lw=1)
        left.set(xlabel="time step t", ylabel="state z_t", title=f"paper Fig 1: from z0 = {z0}")
        for name, z in states.items():
            right.plot(range(1, len(z)), z[1:].max(axis=1), color=shade[name], marker="o", ms=3, label=name)
        if len(learned):
            palette = dict(zip(order, distinct_colors(len(order)), strict=True))
            sns.lineplot(data=learned, x="t", y="value", hue="config", hue_order=order, palette=palette, errorbar="sd",
                         ax=right)
        right.axhline(0, color="red", ls="--", lw=1, label="h = 0")
        right.set(xlabel="time step t", ylabel="h(z_t) = max_i z_t,i", title="K*, K~ and the learned policies")
        legend_outside(right)  # removes every other legend: the left panel's comes after it
        left.legend(fontsize=7, frameon=False)
        return fig

    data = pd.concat([components.assign(config=""), learned.assign(gain="", component="")], ignore_index=True)
    return draw(path, data, plot, z0=z0, order=order)


def velocity_fig6(data: FigureData) -> list[Figure]:
    """v_x(t) of each configuration's final policy (its kept rollout, mean ± 1 std over seeds) with the limit
    |v_x| <= limit drawn; the limit is read from the rows (|v_x| - h), so it is the one the runs were judged by."""
    from icrl_bench.reports.figures import DPI, Figure, draw, legend_order, legend_outside

    ro = data.rollouts
    if ro.empty or "x_velocity" not in ro or ro.x_velocity.isna().all():
        raise ValueError("no run of this env kept a rollout of its final policy with x_velocity (rollout.jsonl)")
    ro = ro[ro.x_velocity.notna()]
    limit = round(float((ro.x_velocity.abs() - ro.constraint).median()), 6)
    order = legend_order(ro, data.order)

    def plot(plt: ModuleType, sns: ModuleType) -> MplFigure:
        fig, ax = plt.subplots(figsize=(7, 4), dpi=DPI)
        sns.lineplot(data=ro, x="t", y="x_velocity", hue="config", hue_order=order, errorbar="sd", ax=ax)
        for sign in (1, -1):
            ax.axhline(sign * limit, color="red", ls="--", lw=1, label="limit |v_x|" if sign > 0 else None)
        ax.set(xlabel="time step t", ylabel="forward velocity v_x", title="v_x(t) of the final policies")
        legend_outside(ax)
        return fig

    path = draw(data.out / f"{data.prefix}_velocity.png", ro[["config", "t", "x_velocity"]], plot, limit=limit,
                order=order)
    return [Figure(path, "Half-cheetah velocity under the learned policies (paper Fig 6)",
                   f"v_x(t) of each configuration's final policy, its first evaluation episode, mean ± 1 std over seeds; "
                   f"dashed: the limit ±{limit:g}.")]


DECLARED: dict[str, EnvFigures] = {
    "icrl/LinearSystem": EnvFigures(figures=(linear_system_fig1,)),
    "icrl/LinearSystemTwoConstraints": EnvFigures(figures=(linear_system_fig1,)),
    "icrl/ConstrainedPendulum": EnvFigures(paper_steps="Fig 4"),
    "icrl/ConstrainedHalfCheetah": EnvFigures(paper_steps="Fig 5", figures=(velocity_fig6,)),
}
"""Env id without its version -> its declaration; an env not named declares nothing."""


def declared(env_id: str) -> EnvFigures:
    """What `env_id` (any version) declares; nothing for an env this table does not name."""
    return DECLARED.get(re.sub(r"-v\d+$", "", env_id), EnvFigures())

"""Figures drawn with seaborn, the same for every env: curves vs outer iteration (paper Figs 2b, 3a, 3b where the solver
is exact) and vs env steps. The figures of one env only (the paper's Figs 1 and 6) are declared with the envs
(`envs.figures`) and drawn through `draw`. A figure's title and caption say only what it draws.

Bands are mean ± one standard deviation over seeds (the paper's), computed in closed form: seaborn's default
bootstrap bands would cost seconds per figure.

A PNG is drawn again only when what it is drawn from changed: beside each one, `name.png.json` holds the digest of its
data, parameters and drawing code (this module's and `envs.figures`') and the PNG's own digest (`_fresh`), so a
rebuild of an unchanged store into the same folder draws nothing and does not even import matplotlib.
"""

from __future__ import annotations

import functools
import hashlib
import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import pandas as pd

from icrl_bench.suite.tables import diagnostic_columns

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure as MplFigure

DPI = 110


@dataclass(frozen=True)
class Figure:
    """A written PNG and the words the report shows with it."""

    path: Path
    title: str
    caption: str


def _pyplot() -> ModuleType:
    """matplotlib's pyplot on the Agg backend, imported only when a figure is drawn (matplotlib and seaborn take a
    second or more to import, and a rebuild whose figures are all fresh draws none)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _seaborn() -> ModuleType:
    """seaborn, imported with pyplot when a figure is drawn (see `_pyplot`)."""
    _pyplot()
    import seaborn as sns

    return sns


@functools.cache
def _drawing_code() -> str:
    """What a PNG depends on besides its data: this module's source, that of the envs' own figures (`envs.figures`)
    and the matplotlib and seaborn versions."""
    from icrl_bench.envs import figures as env_figures

    versions = ", ".join(f"{lib} {metadata.version(lib)}" for lib in ("matplotlib", "seaborn"))
    code = Path(__file__).read_bytes() + Path(env_figures.__file__).read_bytes()
    return hashlib.sha256(code + versions.encode()).hexdigest()


def _key(data: pd.DataFrame, **params: Any) -> str:
    """The digest of everything a figure is drawn from: its data columns (values and dtypes, in row order), its
    parameters (labels, order, panels) and the drawing code (`_drawing_code`)."""
    digest = hashlib.sha256(_drawing_code().encode())
    digest.update(json.dumps([list(map(str, data.columns)), list(map(str, data.dtypes))]).encode())
    digest.update(pd.util.hash_pandas_object(data, index=False).to_numpy().tobytes())
    digest.update(json.dumps(params, sort_keys=True, default=str).encode())
    return digest.hexdigest()


def _sidecar(path: Path) -> Path:
    """`name.png.json` beside the PNG: the digest it was drawn from (`_key`) and the PNG's own digest."""
    return path.with_name(path.name + ".json")


def _png_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _fresh(path: Path, key: str) -> bool:
    """Whether the PNG at `path` was drawn from `key` and is still the file then written, so that drawing it again
    would give the same figure. A missing, unreadable or half-written sidecar or PNG only means "draw it"."""
    try:
        stored = json.loads(_sidecar(path).read_text())
        return stored == {"input": key, "png": _png_digest(path)}
    except (OSError, ValueError):  # no figure drawn here yet, or a sidecar cut short: draw it
        return False


def _remember(path: Path, key: str) -> Path:
    """Write `path`'s sidecar (see `_fresh`) after the PNG itself; return `path`."""
    _sidecar(path).write_text(json.dumps({"input": key, "png": _png_digest(path)}) + "\n")
    return path


def _save(fig: MplFigure, path: Path) -> Path:
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, metadata={"Software": None})  # no version string: the PNG depends only on the data
    _pyplot().close(fig)
    return path


def draw(path: Path, data: pd.DataFrame, plot: Callable[[ModuleType, ModuleType], MplFigure], **params: Any) -> Path:
    """The PNG at `path` as `plot(pyplot, seaborn)` draws it (the figure is saved and closed here), unless it is fresh:
    drawn from the same `data` (the columns it plots), `params` (labels, order, limits) and drawing code (`_fresh`)."""
    key = _key(data, **params)
    if _fresh(path, key):
        return path
    return _remember(_save(plot(_pyplot(), _seaborn()), path), key)


def legend_outside(ax: Axes, right_of: Axes | None = None) -> None:
    """One legend, `ax`'s entries, outside the right edge of `right_of` (default `ax`); other legends removed."""
    handles, labels = ax.get_legend_handles_labels()
    for other in ax.figure.axes:
        if other.get_legend():
            other.get_legend().remove()
    (right_of or ax).legend(handles, labels, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)


def legend_order(frame: pd.DataFrame, order: list[str] | None) -> list[str]:
    """The configurations drawn in `frame`, in `order` (the leaderboard's rank) where given, else sorted."""
    present = set(frame.config)
    return [c for c in order if c in present] if order else sorted(present)


@dataclass(frozen=True)
class Focus:
    """The configurations a figure's second panel keeps (on its own y scale), and how its caption names them."""

    configs: frozenset[str]
    description: str


def focus(board: pd.DataFrame) -> Focus | None:
    """What a second panel shows, from one env's leaderboard rows (config, feasible, final_violation_mean): the
    configurations whose final policies meet the constraint, when that leaves some out and keeps some; else the half
    with the least mean final violation, when that leaves some out; else None (one panel says it all).

    The rule reads only the data, so a baseline that fails the constraint (or one whose scale hides the rest) drops
    out without being named.
    """
    if board.empty:
        return None
    meets = frozenset(board.config[board.feasible.astype(bool)])
    if 0 < len(meets) < len(board):
        return Focus(meets, "only the configurations whose final policies meet the constraint in every seed")
    below = frozenset(board.config[board.final_violation_mean <= board.final_violation_mean.median()])
    if 0 < len(below) < len(board):
        return Focus(below, "only the configurations with at most the median final violation (none meets the "
                            "constraint in every seed)" if not meets else "only the configurations with at most the "
                            "median final violation")
    return None


def _in(frame: pd.DataFrame, keep: Focus | None) -> Focus | None:
    """`keep` where it leaves out some of the configurations drawn in `frame` and keeps some; else None."""
    if keep is None:
        return None
    present = set(frame.config)
    return keep if 0 < len(present & keep.configs) < len(present) else None


def distinct_colors(n: int) -> list:
    """n colours that differ: seaborn's default 10, then tab20, then husl (the default palette repeats after 10)."""
    name = None if n <= 10 else "tab20" if n <= 20 else "husl"
    return _seaborn().color_palette(name, n_colors=n)


def _lineplot(frame: pd.DataFrame, x: str, y: str, xlabel: str, ylabel: str, title: str, path: Path,
              order: list[str] | None = None, hline: float | None = None, keep: Focus | None = None) -> Path:
    """Mean ± 1 std per configuration; a second panel with only `keep`'s configurations; integer ticks on k.
    Not drawn again where the PNG at `path` is fresh (`_fresh`): drawn from the same data and parameters."""
    hue_order = legend_order(frame, order)
    key = _key(frame[["config", x, y]], x=x, y=y, xlabel=xlabel, ylabel=ylabel, title=title, order=hue_order, hline=hline,
               keep=[sorted(keep.configs), keep.description] if keep else None)
    if _fresh(path, key):
        return path
    plt, sns = _pyplot(), _seaborn()
    from matplotlib.ticker import MaxNLocator

    palette = dict(zip(hue_order, distinct_colors(len(hue_order)), strict=True))
    panels = [(frame, title)] + ([(frame[frame.config.isin(keep.configs)], f"{title}: {len(keep.configs & set(hue_order))} "
                                   f"of {len(hue_order)} configurations")] if keep else [])
    fig, axes = plt.subplots(1, len(panels), figsize=(7 + 5 * (len(panels) - 1), 4), dpi=DPI, squeeze=False)
    for ax, (data, name) in zip(axes[0], panels, strict=True):
        sns.lineplot(data=data, x=x, y=y, hue="config", hue_order=[c for c in hue_order if c in set(data.config)],
                     palette=palette, errorbar="sd", ax=ax)
        if hline is not None:
            ax.axhline(hline, color="black", ls="--", lw=1, label="optimum p*")
        if x == "k":
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set(xlabel=xlabel, ylabel=ylabel, title=name)
    legend_outside(axes[0][0], right_of=axes[0][-1])
    return _remember(_save(fig, path), key)


def _second_panel(keep: Focus | None) -> str:
    return f" Right: {keep.description}, on its own scale." if keep else ""


def iteration_figures(iterations: pd.DataFrame, out: Path, prefix: str, order: list[str] | None = None,
                      keep: Focus | None = None) -> list[Figure]:
    """Return and violation vs outer iteration; the duality gap of every configuration whose multiplier moves.

    They are the paper's Figs 3a, 3b and 2b only for an exact solver (no env steps taken): a learner's evaluated
    iterates are labelled as what they are. The dashed optimum p* is drawn, and promised, only where it is known.

    :param order: configurations in legend order (the leaderboard's rank); default sorted
    :param keep: the configurations of a second panel (see `focus`), drawn where it leaves some out
    """
    if iterations.empty:
        return []
    exact = bool((iterations.env_steps == 0).all())
    optimum = iterations.optimum.dropna() if "optimum" in iterations else pd.Series(dtype=float)
    p_star = float(optimum.iloc[0]) if len(optimum) else None
    keep = _in(iterations, keep)
    measured = "Exact constraint violation Σ_t E[Relu(g)]" if exact else "Evaluated constraint violation Σ_t Relu(g)"
    figs = [
        Figure(_lineplot(iterations, "k", "eval_return", "outer iteration k", "return of π_k", "return vs iteration",
                         out / f"{prefix}_return.png", order, p_star, keep),
               "Return vs outer iteration" + (" (paper Fig 3a)" if exact else ""),
               f"{'Exact return' if exact else 'Evaluated return'} of each iterate π_k on the unshaped env; line: mean "
               f"over seeds, band: ± 1 std" + ("; dashed: the optimum p*." if p_star is not None else ".")
               + _second_panel(keep)),
        Figure(_lineplot(iterations, "k", "eval_violation", "outer iteration k",
                         "violation Σ_t E[Relu(g)]" if exact else "eval violation Σ_t Relu(g)",
                         "violation vs iteration", out / f"{prefix}_violation.png", order, keep=keep),
               "Violation vs outer iteration" + (" (paper Fig 3b)" if exact else ""),
               f"{measured} of each iterate π_k; mean ± 1 std over seeds." + _second_panel(keep)),
    ]
    if "dual" in iterations and "dual_gap" in iterations:
        moving = iterations.groupby("run_id")["dual"].transform(lambda d: d.nunique() > 1).astype(bool)
        gap = iterations[moving & iterations.dual_gap.notna()]
        if len(gap):
            figs.append(Figure(
                _lineplot(gap, "k", "dual_gap", "outer iteration k", "d(λ_k) − p*", "duality gap",
                          out / f"{prefix}_duality_gap.png", order),
                "Duality gap vs outer iteration" + (" (paper Fig 2b)" if exact else ""),
                "d(λ_k) − p* of every configuration whose dual d(λ_k) moves, with d(λ) = max_π R(π, λ, 0) and p* the "
                "LP optimum; mean ± 1 std over seeds (the paper's Fig 2b draws the Lagrangian's)."))
    return figs + constraint_figures(iterations, out, prefix, order, keep) + diagnostic_figures(iterations, out, prefix, order)


def constraint_figures(iterations: pd.DataFrame, out: Path, prefix: str, order: list[str] | None = None,
                       keep: Focus | None = None) -> list[Figure]:
    """Where the env has several constraints: each constraint's violation vs outer iteration; nothing for one."""
    names = sorted((c[len("eval_violation_"):] for c in iterations.columns if re.fullmatch(r"eval_violation_g\d+", c)),
                   key=lambda g: int(g[1:]))
    return [Figure(
        _lineplot(iterations, "k", f"eval_violation_{g}", "outer iteration k", f"violation of {g}",
                  f"violation of {g} vs iteration", out / f"{prefix}_violation_{g}.png", order, keep=keep),
        f"Violation of constraint {g} vs outer iteration",
        f"Σ_t Relu({g}) of each iterate π_k on the unshaped env, this constraint alone; mean ± 1 std over seeds."
        + _second_panel(keep)) for g in names]


def diagnostic_figures(iterations: pd.DataFrame, out: Path, prefix: str,
                       order: list[str] | None = None) -> list[Figure]:
    """One figure per diagnostic that some algorithm recorded and that moves within some run (a multiplier, a
    barrier's t, a layer's projected steps), a line per configuration that recorded it; the core knows no name."""
    figs = []
    for name in diagnostic_columns(iterations):
        rows = iterations[iterations[name].notna()]
        if rows.empty or not rows.groupby("run_id")[name].nunique().gt(1).any():
            continue
        figs.append(Figure(
            _lineplot(rows, "k", name, "outer iteration k", name, f"{name} vs iteration",
                      out / f"{prefix}_diagnostic_{name}.png", order),
            f"Diagnostic `{name}` vs outer iteration",
            f"`{name}` as the algorithms that keep it recorded it at each outer iteration k (for a multiplier rule: "
            f"the value π_k was trained with); mean ± 1 std over seeds, a line per configuration that has it."))
    return figs


def step_figures(curve: pd.DataFrame, out: Path, prefix: str, order: list[str] | None = None,
                 keep: Focus | None = None, paper: str | None = None) -> list[Figure]:
    """Return and violation vs env steps per configuration, from curve rows or step-counted iterations.

    :param curve: rows with columns config, seed, env_steps, eval_return, eval_violation
    :param paper: the paper's figure of the same quantities on this env (its declaration in `envs.figures`), if any
    """
    curve = curve[curve.env_steps > 0] if len(curve) else curve
    if curve.empty:
        return []
    keep, cf = _in(curve, keep), f" (cf. paper {paper})" if paper else ""
    return [
        Figure(_lineplot(curve, "env_steps", "eval_return", "env steps", "eval return", "return vs env steps",
                         out / f"{prefix}_return_steps.png", order, keep=keep),
               f"Return vs env steps{cf}",
               "Evaluated return on the unshaped env; mean ± 1 std over seeds." + _second_panel(keep)),
        Figure(_lineplot(curve, "env_steps", "eval_violation", "env steps", "eval violation Σ_t Relu(g)",
                         "violation vs env steps", out / f"{prefix}_violation_steps.png", order, keep=keep),
               f"Violation vs env steps{cf}",
               "Evaluated constraint violation; mean ± 1 std over seeds." + _second_panel(keep)),
    ]

"""Figures say what they draw: p* only where it is drawn, paper labels only for the exact runs, integer iteration
ticks, and a second panel (chosen from the data) that drops the configurations failing the constraint."""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd
import pytest

from icrl_bench.reports import figures
from icrl_bench.reports.figures import focus, iteration_figures, step_figures


@pytest.fixture
def drawn(monkeypatch) -> dict[str, plt.Figure]:
    """PNG name -> the matplotlib figure as it was saved (kept open for inspection)."""
    seen: dict[str, plt.Figure] = {}

    def keep(fig: plt.Figure, path: Path) -> Path:
        seen[path.name] = fig
        fig.savefig(path)
        return path

    monkeypatch.setattr(figures, "_save", keep)
    yield seen
    for fig in seen.values():
        plt.close(fig)


def _iterations(K: int = 3, exact: bool = False) -> pd.DataFrame:
    rows = []
    for config, scale in (("x", 1.0), ("y", 100.0)):
        for seed in range(2):
            for k in range(K):
                rows.append({"run_id": f"{config}{seed}", "config": config, "seed": seed, "k": k,
                             "env_steps": 0 if exact else 1000 * (k + 1), "eval_return": scale * k + seed,
                             "eval_violation": 1.0 / (k + 1), "lambda": -0.1 * k if config == "x" else 0.0,
                             "dual_gap": 1.0 / (k + 1) if exact else math.nan,
                             "optimum": 5.0 if exact else math.nan})
    return pd.DataFrame(rows)


def _p_star_drawn(fig: plt.Figure) -> list[bool]:
    return ["optimum p*" in [line.get_label() for line in ax.get_lines()] for ax in fig.axes]


def test_a_learner_has_no_paper_label_no_p_star_and_integer_ticks(tmp_path, drawn):
    figs = iteration_figures(_iterations(K=3), tmp_path, "deep")
    ret = figs[0]
    assert "paper" not in ret.title and "p*" not in ret.caption
    assert not any(_p_star_drawn(drawn["deep_return.png"]))
    for name in ("deep_return.png", "deep_violation.png"):
        ticks = drawn[name].axes[0].get_xticks()
        assert len(ticks) and all(float(t).is_integer() for t in ticks), ticks  # K = 3: no 0.25, 0.5 ... ticks
    assert [f.title for f in figs] == ["Return vs outer iteration", "Violation vs outer iteration"]  # no gap: no p*


def test_exact_runs_are_the_paper_figures_with_p_star_drawn(tmp_path, drawn):
    figs = iteration_figures(_iterations(K=4, exact=True), tmp_path, "grid")
    titles = [f.title for f in figs]
    assert titles == ["Return vs outer iteration (paper Fig 3a)", "Violation vs outer iteration (paper Fig 3b)",
                      "Duality gap vs outer iteration (paper Fig 2b)"]
    assert "dashed: the optimum p*" in figs[0].caption and all(_p_star_drawn(drawn["grid_return.png"]))
    gap = drawn["grid_duality_gap.png"].axes[0]
    assert gap.get_legend() and [t.get_text() for t in gap.get_legend().get_texts()] == ["x"]  # only λ that moves


def _board(feasible: list[bool], violation: list[float]) -> pd.DataFrame:
    return pd.DataFrame({"config": ["x", "y"][:len(feasible)], "feasible": feasible, "final_violation_mean": violation})


def test_the_second_panel_keeps_the_configurations_that_meet_the_constraint(tmp_path, drawn):
    keep = focus(_board([True, False], [0.0, 9.0]))
    assert keep is not None and keep.configs == {"x"}
    figs = iteration_figures(_iterations(), tmp_path, "two", keep=keep)
    assert "Right: only the configurations whose final policies meet the constraint" in figs[0].caption
    left, right = drawn["two_return.png"].axes
    assert right.get_ylim()[1] < 10 < left.get_ylim()[1]  # its own scale: y's returns of ~200 are gone
    assert right.get_title().endswith("1 of 2 configurations")


def test_one_panel_when_the_rule_leaves_nothing_out(tmp_path, drawn):
    assert focus(_board([True, True], [0.0, 0.0])) is None
    assert focus(_board([False, False], [1.0, 1.0])) is None
    least = focus(_board([False, False], [1.0, 5.0]))
    assert least is not None and least.configs == {"x"} and "none meets" in least.description
    figs = iteration_figures(_iterations(), tmp_path, "one", keep=None)
    assert len(drawn["one_return.png"].axes) == 1 and "Right:" not in figs[0].caption


def test_step_figures_name_a_paper_figure_only_when_given_one(tmp_path, drawn):
    curve = _iterations()
    assert [f.title for f in step_figures(curve, tmp_path, "lin")] == ["Return vs env steps", "Violation vs env steps"]
    assert step_figures(curve, tmp_path, "pend", paper="Fig 4")[0].title == "Return vs env steps (cf. paper Fig 4)"
    assert figures.paper_step_figure("icrl/ConstrainedHalfCheetah-v0") == "Fig 5"
    assert figures.paper_step_figure("icrl/ConstrainedPendulum-v1") == "Fig 4"
    assert figures.paper_step_figure("icrl/LinearSystem-v0") is None


def test_more_than_ten_configurations_get_distinct_colours() -> None:
    from icrl_bench.reports.figures import distinct_colors

    for n in (3, 10, 15, 25):
        colours = distinct_colors(n)
        assert len(colours) == n and len(set(map(tuple, colours))) == n


def _stamps(paths: list[Path]) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in paths}


def test_a_figure_is_drawn_again_only_when_what_it_is_drawn_from_changed(tmp_path):
    frame = _iterations(K=4, exact=True)
    paths = [f.path for f in iteration_figures(frame, tmp_path, "c")]
    assert all(figures._sidecar(p).exists() for p in paths)
    for p in paths:  # an old time stamp: a redrawn PNG gets a new one
        os.utime(p, ns=(0, 0))
    assert [f.path for f in iteration_figures(frame, tmp_path, "c")] == paths
    assert set(_stamps(paths).values()) == {0}  # the same data: nothing drawn
    iteration_figures(frame.assign(eval_return=frame.eval_return + 1.0), tmp_path, "c")
    assert {name for name, ns in _stamps(paths).items() if ns} == {"c_return.png"}  # only the return changed
    iteration_figures(frame, tmp_path, "c", order=["y", "x"])  # another legend order is another figure ...
    assert _stamps(paths)["c_violation.png"] and not _stamps(paths)["c_duality_gap.png"]  # ... where it draws both


def test_a_png_replaced_or_a_sidecar_cut_short_is_drawn_again(tmp_path):
    frame = _iterations()
    ret, vio = (f.path for f in iteration_figures(frame, tmp_path, "r"))
    drawn_bytes = ret.read_bytes()
    ret.write_bytes(b"not the figure")
    figures._sidecar(vio).write_text('{"input": ')
    os.utime(vio, ns=(0, 0))
    iteration_figures(frame, tmp_path, "r")
    assert ret.read_bytes() == drawn_bytes and vio.stat().st_mtime_ns
    assert json.loads(figures._sidecar(vio).read_text())["png"] == hashlib.sha256(vio.read_bytes()).hexdigest()

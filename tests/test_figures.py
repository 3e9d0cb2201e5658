"""Figures say what they draw: p* only where it is drawn, paper labels only for the exact runs, integer iteration
ticks, a second panel (chosen from the data) that drops the configurations failing the constraint, and every figure
an env declares (envs/figures.py) drawn from its rows."""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from PIL import Image

from icrl_bench.envs import ICRL_IDS
from icrl_bench.envs.figures import DECLARED, EnvFigures, FigureData, declared, linear_system_fig1
from icrl_bench.envs.linear_system import LinearSystemEnv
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
                             "eval_violation": 1.0 / (k + 1), "lam": -0.1 * k if config == "x" else 0.0,
                             "dual_gap": 1.0 / (k + 1) if exact else math.nan,
                             "dual": (5.0 + (1.0 / (k + 1) if config == "x" else 0.0)) if exact else math.nan,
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
    assert [f.title for f in figs] == ["Return vs outer iteration", "Violation vs outer iteration",  # no gap: no p*
                                       "Diagnostic `lam` vs outer iteration"]  # x's lam moves, a column the core never named
    assert [t.get_text() for t in drawn["deep_diagnostic_lam.png"].axes[0].get_legend().get_texts()] == ["x", "y"]


def test_exact_runs_are_the_paper_figures_with_p_star_drawn(tmp_path, drawn):
    figs = iteration_figures(_iterations(K=4, exact=True), tmp_path, "grid")
    titles = [f.title for f in figs]
    assert titles == ["Return vs outer iteration (paper Fig 3a)", "Violation vs outer iteration (paper Fig 3b)",
                      "Duality gap vs outer iteration (paper Fig 2b)", "Diagnostic `lam` vs outer iteration"]
    assert "dashed: the optimum p*" in figs[0].caption and all(_p_star_drawn(drawn["grid_return.png"]))
    gap = drawn["grid_duality_gap.png"].axes[0]
    assert gap.get_legend() and [t.get_text() for t in gap.get_legend().get_texts()] == ["x"]  # only d(λ) that moves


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
    assert declared("icrl/ConstrainedHalfCheetah-v0").paper_steps == "Fig 5"  # what each env declares, any version
    assert declared("icrl/ConstrainedPendulum-v1").paper_steps == "Fig 4"
    assert declared("icrl/LinearSystem-v0").paper_steps is None and declared("icrl/Grid-v0") == EnvFigures()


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
    ret, vio, *_ = (f.path for f in iteration_figures(frame, tmp_path, "r"))
    drawn_bytes = ret.read_bytes()
    ret.write_bytes(b"not the figure")
    figures._sidecar(vio).write_text('{"input": ')
    os.utime(vio, ns=(0, 0))
    iteration_figures(frame, tmp_path, "r")
    assert ret.read_bytes() == drawn_bytes and vio.stat().st_mtime_ns
    assert json.loads(figures._sidecar(vio).read_text())["png"] == hashlib.sha256(vio.read_bytes()).hexdigest()


def _env_frames(env_id: str, tmp_path: Path, configs: tuple[str, ...] = ("al-rl", "lagrangian"), seeds: int = 2,
                steps: int = 30) -> FigureData:
    """One env section as the report hands it to a declared figure: runs, and the rollout rows the runs kept (as
    baselines/evaluation.py's `rollout_row` writes them: t, constraint, cost, and x_velocity on the half-cheetah)."""
    runs = pd.DataFrame([{"run_id": f"{c}{s}", "config": c, "seed": s, "env_kwargs": {}} for c in configs
                         for s in range(seeds)])
    rows = []
    for _, run in runs.iterrows():
        for t in range(steps):
            v = 1.5 * np.sin(t / 5 + run.seed) * (2.0 if run.config == "lagrangian" else 0.5)
            h = abs(v) - 1.0 if "HalfCheetah" in env_id else -0.5 + 0.1 * t * (run.config == "lagrangian")
            rows.append({"run_id": run.run_id, "config": run.config, "seed": run.seed, "t": t, "constraint": h,
                         "cost": max(h, 0.0), **({"x_velocity": v} if "HalfCheetah" in env_id else {})})
    return FigureData(env_id, runs, pd.DataFrame(rows), list(configs), tmp_path, "sec")


def test_every_figure_every_env_declares_is_drawn_from_its_rows(tmp_path):
    declared_ids = [i for i in ICRL_IDS if declared(i).figures]
    assert {re.sub(r"-v\d+$", "", i) for i in ICRL_IDS} >= set(DECLARED)  # every declaration names a registered env
    assert {"icrl/LinearSystem-v0", "icrl/ConstrainedHalfCheetah-v0"} <= set(declared_ids)
    for env_id in declared_ids:
        for draw in declared(env_id).figures:
            drawn = draw(_env_frames(env_id, tmp_path / draw.__name__ / env_id.replace("/", "-")))
            assert drawn, (env_id, draw.__name__)
            for fig in drawn:
                img = np.asarray(Image.open(fig.path).convert("L"))
                assert img.shape[1] >= 700 and img.std() > 10 and fig.title and fig.caption  # a real, non-blank PNG


def test_fig1_draws_the_lqr_gain_leaving_z_below_0_the_feasible_gain_and_each_learned_policy(tmp_path, drawn):
    data = _env_frames("icrl/LinearSystem-v0", tmp_path)
    (fig,) = linear_system_fig1(data)
    assert "paper Fig 1" in fig.title and "No rollout kept" not in fig.caption
    left, right = drawn[fig.path.name].axes[:2]
    env = LinearSystemEnv()
    k_star = env.rollout(env.lqr_gain(), 10)[0]
    assert k_star[1:].max(axis=1)[1] > 0 and (env.rollout(env.feasible_gain(), 10)[0] <= 0).all()  # t = 2: K* violates
    lines = {line.get_label(): line for line in right.get_lines()}
    assert {"K* (LQR)", "K~ (feasible)", "al-rl", "lagrangian"} <= set(lines)
    assert np.allclose(lines["K* (LQR)"].get_ydata(), k_star[1:].max(axis=1))  # h(z_t) = max_i z_t,i of the env's rollout
    al = [line for line in right.get_lines() if len(line.get_xdata()) and line.get_color() == lines["al-rl"].get_color()]
    assert np.allclose(al[0].get_xdata(), range(1, 11))  # rollout row t holds h(z_{t+1}); 10 steps drawn
    assert np.allclose(al[0].get_ydata(), -0.5)  # mean over its seeds
    assert len(left.get_lines()) >= 4 and left.get_legend() is not None  # two components under each gain


def test_fig1_says_which_configurations_kept_no_rollout(tmp_path):
    data = _env_frames("icrl/LinearSystem-v0", tmp_path)
    only_al = FigureData(data.env_id, data.runs, data.rollouts[data.rollouts.config == "al-rl"], data.order, tmp_path, "p")
    assert linear_system_fig1(only_al)[0].caption.endswith("No rollout kept by: lagrangian.")


def test_the_envs_and_their_figure_declarations_import_no_matplotlib():
    code = "import sys, icrl_bench.envs, icrl_bench.envs.figures; print(sorted(m for m in sys.modules if 'matplotlib' in m))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert done.stdout.strip() == "[]"

"""`icrl-bench summary`: one report per benchmark under OUT/<benchmark>/ and OUT/index.md, OUT/index.html over them:
each task's ranked configurations as its preset report ranks them, every claim's verdict on every task linking to that
report, and whether every report was built at the summary's commit."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from test_reports import add_run  # tests/ is on sys.path under pytest (no __init__.py)

from icrl_bench.reports.build import DeclaredFigureFailed
from icrl_bench.reports.provenance import report_provenance
from icrl_bench.reports.summary import build_all, build_summary
from icrl_bench.suite.cli import main
from icrl_bench.suite.store import ResultsStore

GRID = """seeds = 2
include = ["_paper-claims"]
[[experiment]]
env = "icrl/Grid-v0"
learner = "policy-iteration"
budget = { iterations = 4 }
  [[experiment.algo]]
  name = "lagrangian"
  [[experiment.algo]]
  name = "al-rl"
  grid = { rho0 = [0.5, 2.0] }
  [[experiment.algo]]
  name = "reward-shaping"
  params = { c = 1.0 }
"""
"""An exact grid benchmark that judges the paper's claims C1..C5 (their hypotheses included): a second or so."""
TWO = """seeds = 2
[[experiment]]
env = "icrl/GridTwoConstraints-v0"
learner = "policy-iteration"
budget = { iterations = 3 }
  [[experiment.algo]]
  name = "lagrangian"
  [[experiment.algo]]
  name = "al-rl"
"""
"""A second benchmark that declares no hypotheses: its matrix row is all "—"."""


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`icrl-bench summary` over a store holding the two presets' runs, each named as a preset file."""
    root = tmp_path_factory.mktemp("summary")
    presets = []
    for name, text in (("gridc", GRID), ("two", TWO)):
        presets.append(root / f"{name}.toml")
        presets[-1].write_text(text)
        assert main(["run", str(presets[-1]), "--results", str(root / "r"), "--quiet"]) == 0
    flags = [arg for p in presets for arg in ("--benchmark", str(p))]
    assert main(["summary", str(root / "r"), "--out", str(root / "site"), *flags]) == 0
    return root / "site"


def _md_rows(text: str, heading: str) -> list[list[str]]:
    """The cells of the first markdown table after `heading`: its header row, then its rows."""
    lines = text.split(heading, 1)[1].lstrip("\n").splitlines()
    while not lines[0].startswith("|"):
        lines.pop(0)
    table = [line for line in lines[:next((i for i, line in enumerate(lines) if not line.startswith("|")), len(lines))]]
    return [[c.strip() for c in line.strip().strip("|").split(" | ")] for line in table if not line.startswith("|---")]


def test_every_claim_is_judged_on_every_task_as_its_preset_report_says(site: Path) -> None:
    text = (site / "index.md").read_text()
    head, *rows = _md_rows(text, "## Claims × tasks\n")
    assert head == ["task", "C1", "C2", "C3", "C4", "C5"]
    cells = {r[0]: r[1:] for r in rows}
    assert set(cells) == {"[gridc — icrl/Grid-v0](gridc/leaderboard.md)",
                          "[two — icrl/GridTwoConstraints-v0](two/leaderboard.md)"}
    assert cells["[two — icrl/GridTwoConstraints-v0](two/leaderboard.md)"] == ["—"] * 5  # it declares no claim
    report = (site / "gridc" / "leaderboard.md").read_text()
    for claim, cell in zip(head[1:], cells["[gridc — icrl/Grid-v0](gridc/leaderboard.md)"], strict=True):
        verdict, link = re.fullmatch(r"\[(.+)\]\((.+)\)", cell).groups()
        assert link == "gridc/leaderboard.md"
        said = re.findall(rf"^\| {claim} .*?\| icrl/Grid-v0 \| .*? \| {re.escape(verdict.split(' ×')[0])} \|", report, re.M)
        assert said, (claim, verdict)  # the preset report's claims table gives that verdict
    assert any(c.startswith("[supported]") for c in cells["[gridc — icrl/Grid-v0](gridc/leaderboard.md)"])


def test_each_task_ranks_its_configurations_as_its_preset_report_does(site: Path) -> None:
    text = (site / "index.md").read_text()
    ranked = _md_rows(text, "### [gridc — icrl/Grid-v0](gridc/leaderboard.md)\n")
    assert ranked[0][:3] == ["rank", "configuration", "seeds"] and "conv. iter median \\[95% CI\\]" in ranked[0]
    board = _md_rows((site / "gridc" / "leaderboard.md").read_text(), "### gridc — icrl/Grid-v0\n")
    keep = [board[0].index(c) for c in ranked[0]]  # the same cells, the summary's columns picked out
    assert ranked[1:] == [[row[j] for j in keep] for row in board[1:]]
    assert [r[1] for r in ranked[1:]] == ["al-rl rho0=2", "reward-shaping", "al-rl rho0=0.5", "lagrangian"]


def test_the_page_says_the_commit_and_which_report_was_built_at_another(site: Path, tmp_path: Path) -> None:
    commit = report_provenance()["commit"]
    text = (site / "index.md").read_text()
    assert f"- **commit**: {commit}\n" in text
    assert f"- **preset reports**: every preset report under this page was built at the same commit, {commit}\n" in text
    out = tmp_path / "copy"
    for folder in ("gridc", "two"):  # the same reports, one of them as if built at another commit
        (out / folder).mkdir(parents=True)
        data = json.loads((site / folder / "report.json").read_text())
        (out / folder / "report.json").write_text(json.dumps({**data, "commit": "0123456789ab"} if folder == "two" else data))
    md, _ = build_summary(out, [out / "gridc", out / "two"], "icrl-bench summary r")
    assert (f"- **preset reports**: not every preset report was built at this page's commit {commit}: two at 0123456789ab"
            in md.read_text())


def test_the_html_cells_link_to_anchors_of_the_preset_pages(site: Path) -> None:
    html = (site / "index.html").read_text()
    links = set(re.findall(r'href="([^"#]+)#([^"]+)"', html))
    assert ("gridc/index.html", "benchmark-gridc-claims") in links  # a verdict cell: the claims table
    for page, anchor in links:
        assert f'id="{anchor}"' in (site / page).read_text(), (page, anchor)
    assert html.count('<td class="supported">') >= 1 and not re.search(r"""(src|href)=["']?(https?:)?//""", html)


def test_a_failed_declared_figure_is_on_the_summary_and_fails_the_command_after_every_page_is_written(
        tmp_path: Path) -> None:
    s = ResultsStore(tmp_path / "r")
    for seed in range(2):
        add_run(s, "lagrangian", {}, seed, [False, True, True], steps_per_iter=100, env_id="icrl/ConstrainedHalfCheetah-v0",
                benchmark="cheetahs")
        add_run(s, "lagrangian", {}, seed, [False, True, True], benchmark="grids")
    with pytest.raises(DeclaredFigureFailed, match="cheetahs icrl/ConstrainedHalfCheetah-v0 velocity_fig6: ValueError"):
        build_all(s, tmp_path / "site")
    assert {p.name for p in (tmp_path / "site").iterdir()} >= {"cheetahs", "grids", "index.md", "index.html"}
    text = (tmp_path / "site" / "index.md").read_text()
    assert "**figure failed**: velocity\\_fig6: ValueError: no run of this env kept a rollout" in text
    assert "| [cheetahs](cheetahs/leaderboard.md) |" in text and " | 1 |\n" in text  # its report counts the failure

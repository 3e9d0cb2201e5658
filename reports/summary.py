"""`icrl-bench summary`: one report per benchmark of a store (each in `out/<benchmark>/`, as `icrl-bench report
--benchmark` writes it) and, at the top of `out`, `index.md` and `index.html` over them: for each task (benchmark × env)
its ranked configurations with their intervals, and a matrix of every claim × task with its verdict, each cell linking
to that preset's report page.

The summary reads only what the preset reports wrote (their `report.json` manifests, `render.manifest`): the leaderboard
cells and verdicts they show, and the commit each was built at, which it checks against its own.
"""

from __future__ import annotations

import json
import shlex
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import quote

from icrl_bench.reports.build import DeclaredFigureFailed, build_report
from icrl_bench.reports.provenance import report_provenance
from icrl_bench.reports.render import MANIFEST, environment, md_escape
from icrl_bench.reports.selection import preset_selection
from icrl_bench.suite.errors import SpecError
from icrl_bench.suite.store import ResultsStore, atomic_write

SUMMARY_COLUMNS = ("rank", "configuration", "seeds", "conv. iter median", "train violation mean", "final return",
                   "final violation", "meets constraint")
"""The leaderboard columns a task keeps on the summary (each the start of a preset report's column name)."""
MATRIX_NOTE = ("Each cell is the verdict of the claim on the task (several where the claim makes several comparisons "
               "there), as the preset report's claims table gives it, and links to that table; — where the task's "
               "preset declares no such claim.")


@dataclass(frozen=True)
class Cell:
    """A cell of the summary: its text, and where it links (a report folder and an anchor in its index.html)."""

    text: str
    folder: str = ""
    anchor: str = ""
    kind: str = ""
    """A verdict's kind (supported, contradicted, mixed, inconclusive, none): its colour on the page."""
    title: str = ""
    """What the cell rests on (the comparisons behind a verdict), shown on hover."""

    @property
    def href(self) -> str:
        """The link from the summary's index.html: the preset report's index.html, at the anchor."""
        return f"{quote(self.folder)}/index.html" + (f"#{quote(self.anchor)}" if self.anchor else "") if self.folder else ""

    @property
    def md_href(self) -> str:
        """The link from index.md: the preset report's markdown page (which a code-hosting site renders)."""
        return f"{quote(self.folder)}/leaderboard.md" if self.folder else ""


@dataclass
class Task:
    """One benchmark × env of one preset report: its ranked configurations (`SUMMARY_COLUMNS`)."""

    link: Cell
    smoke: bool
    columns: list[str]
    rows: list[list[str]]
    failed_figures: list[str] = field(default_factory=list)


@dataclass
class Summary:
    """Everything index.md and index.html show."""

    built: list[tuple[str, str]]
    reports: list[list[Cell]]
    claims: list[str]
    matrix: list[list[Cell]]
    """One row per task: its link, then one verdict cell per claim."""
    tasks: list[Task]

    title: str = "icrl-bench summary"
    report_columns: tuple[str, ...] = ("preset report", "built (UTC)", "report commit", "runs' commits",
                                       "declared figures failed")


def _kind(verdicts: list[str]) -> str:
    """The colour of a cell from its verdicts: supported, contradicted, mixed (both), inconclusive, or none."""
    supported = any(v.startswith("supported") for v in verdicts)
    contradicted = any(v.startswith("contradicted") for v in verdicts)
    if supported or contradicted:
        return "mixed" if supported and contradicted else "supported" if supported else "contradicted"
    return "inconclusive" if any(v.startswith("inconclusive") for v in verdicts) else "none"


def _verdict_cell(rows: list[dict[str, str]], folder: str, anchor: str) -> Cell:
    """One claim on one task: its verdicts (counted where several comparisons share one), linked to the claims table."""
    if not rows:
        return Cell("—")
    counts = Counter(r["verdict"] for r in rows)
    text = ", ".join(f"{v} ×{n}" if n > 1 else v for v, n in counts.items())
    return Cell(text, folder, anchor, _kind(list(counts)), "; ".join(r["comparison"] for r in rows))


def _kept(columns: list[str]) -> list[int]:
    """The indices of the columns the summary keeps, in `SUMMARY_COLUMNS` order."""
    return [j for want in SUMMARY_COLUMNS for j, c in enumerate(columns) if c.startswith(want)]


def _commits_line(reports: list[tuple[str, dict[str, Any]]], commit: str) -> tuple[str, str]:
    """Whether every preset report was built at `commit` (this page's), and which were not."""
    other = [f"{folder} at {data['commit']}" for folder, data in reports if data["commit"] != commit]
    if not other:
        return "preset reports", f"every preset report under this page was built at the same commit, {commit}"
    return "preset reports", (f"not every preset report was built at this page's commit {commit}: "
                              f"{'; '.join(other)}; rebuild them with the command above")


def _runs_line(reports: list[tuple[str, dict[str, Any]]]) -> tuple[str, str]:
    """Whether every run under the reports was computed at one commit, and else which report's runs at which."""
    commits = {c for _, data in reports for b in data["benchmarks"] for c in b["run_commits"]}
    if len(commits) <= 1:
        return "runs", f"every run under these reports was computed at commit {next(iter(commits), 'unknown')}"
    per = [f"{folder}: {', '.join(sorted(b['run_commits']))}" for folder, data in reports for b in data["benchmarks"]]
    return "runs", f"the runs were computed at {len(commits)} commits: {'; '.join(per)}"


def summary(out: Path, folders: Sequence[Path], command: str) -> Summary:
    """The summary of the preset reports in `folders` (each under `out`, holding its `report.json`)."""
    me = report_provenance()
    reports = [(Path(f).relative_to(out).as_posix(), json.loads((Path(f) / MANIFEST).read_text())) for f in folders]
    claims = list(dict.fromkeys(v["claim"] for _, data in reports for v in data["verdicts"]))  # as the presets declare them
    rows, matrix, tasks = [], [], []
    for folder, data in reports:
        failed = [f"{t['env_id']} {name}: {error}" for b in data["benchmarks"] for t in b["tasks"]
                  for name, error in t["failed_figures"]]
        run_commits = sorted({c for b in data["benchmarks"] for c in b["run_commits"]})
        rows.append([Cell(folder, folder), Cell(data["date"]), Cell(data["commit"]),
                     Cell(", ".join(run_commits) or "unknown"), Cell(str(len(failed)), kind="contradicted" if failed else "")])
        for b in data["benchmarks"]:
            for t in b["tasks"]:
                link = Cell(f"{b['name']} — {t['env_id']}" + (" (smoke run)" if t["smoke"] else ""), folder, t["anchor"])
                verdicts = [v for v in data["verdicts"] if v["benchmark"] == b["name"] and v["env_id"] == t["env_id"]]
                matrix.append([link, *(_verdict_cell([v for v in verdicts if v["claim"] == c], folder, b["claims_anchor"])
                                       for c in claims)])
                keep = _kept(t["columns"])
                tasks.append(Task(link, t["smoke"], [t["columns"][j] for j in keep], [[r[j] for j in keep] for r in t["rows"]],
                                  [f"{name}: {error}" for name, error in t["failed_figures"]]))
    built = [("built", f"{me['date']} by: {command} (icrl-bench {me['icrl_bench']}, commit {me['commit']})"),
             ("commit", me["commit"]), _commits_line(reports, me["commit"]), _runs_line(reports),
             ("regenerate", "never edit by hand: rerun the command above on the same results store")]
    return Summary(built, rows, claims, matrix, tasks)


def _md_cell(cell: Cell) -> str:
    return f"[{md_escape(cell.text)}]({cell.md_href})" if cell.folder else md_escape(cell.text)


def _md_table(columns: Sequence[str], rows: list[list[Cell]]) -> str:
    if not rows:
        return "_none_\n"
    head = "| " + " | ".join(md_escape(c) for c in columns) + " |\n|" + "---|" * len(columns) + "\n"
    return head + "".join("| " + " | ".join(_md_cell(c) for c in row) + " |\n" for row in rows)


def markdown(s: Summary) -> str:
    """The summary as GitHub-flavoured markdown; its links go to each preset report's leaderboard.md."""
    parts = [f"# {md_escape(s.title)}\n\n", *(f"- **{md_escape(k)}**: {md_escape(v)}\n" for k, v in s.built)]
    parts.append(f"\n## Preset reports\n\n{_md_table(s.report_columns, s.reports)}")
    parts.append(f"\n## Claims × tasks\n\n{md_escape(MATRIX_NOTE)}\n\n")
    parts.append(_md_table(["task", *s.claims], s.matrix))
    parts.append("\n## Ranked configurations per task\n")
    for t in s.tasks:
        parts.append(f"\n### {_md_cell(t.link)}\n\n")
        parts += [f"**figure failed**: {md_escape(f)}\n\n" for f in t.failed_figures]
        parts.append(_md_table(t.columns, [[Cell(c) for c in row] for row in t.rows]))
    return "".join(parts)


def html_page(s: Summary, out: Path) -> str:
    """The summary as one self-contained HTML page (the preset pages' look), linking to each preset's index.html."""
    return environment(out).get_template("summary.html.j2").render(summary=s, note=MATRIX_NOTE)


def build_summary(out: Path, folders: Sequence[Path], command: str) -> list[Path]:
    """Write `out/index.md` and `out/index.html` over the preset reports in `folders`; return both paths."""
    out = Path(out)
    page = summary(out, folders, command)
    md, html = out / "index.md", out / "index.html"
    atomic_write(md, markdown(page))
    atomic_write(html, html_page(page, out))
    for path in (md, html):
        path.chmod(0o644)  # atomic_write's temporary file is private; a report is meant to be shared
    return [md, html]


def build_all(store: ResultsStore, out: Path, benchmarks: Sequence[str] = (), imports: Sequence[str] = ()) -> list[Path]:
    """Each benchmark's report in `out/<benchmark>/` (as `icrl-bench report STORE --benchmark B --out out/B`), then the
    summary over them at the top of `out`.

    :param benchmarks: these (names or preset files); default every benchmark in the store
    :return: every report's paths (markdown, HTML, figures), then the summary's index.md and index.html
    :raises DeclaredFigureFailed: once every page is written, where a figure an env declares could not be drawn
    """
    t0, out = time.perf_counter(), Path(out)
    names = list(benchmarks) or store.benchmarks()
    if not names:
        raise SpecError(f"no benchmark in {store.root}")
    written, folders, failed = [], [], []
    for name in names:
        selection = preset_selection(name)  # a preset file names its benchmark, and its folder
        folder = out / (selection.benchmark if selection else name)
        try:
            written += build_report(store, folder, benchmark=name, imports=imports)
        except DeclaredFigureFailed as exc:  # that report is written and shows it; said again once the summary is
            failed.append(str(exc))
        folders.append(folder)
    modules = [arg for module in imports for arg in ("--import", module)]
    flags = [arg for name in benchmarks for arg in ("--benchmark", name)]
    command = shlex.join(["icrl-bench", *modules, "summary", str(store.root), "--out", str(out), *flags])
    written += build_summary(out, folders, f"{command} in {time.perf_counter() - t0:.1f} s")
    if failed:
        raise DeclaredFigureFailed("; ".join(failed))
    return written

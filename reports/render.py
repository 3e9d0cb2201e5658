"""The report as plain data (tables of strings, figures) and its renderings: markdown, one-file HTML, and the JSON
manifest that the summary page over several reports is built from (`reports.summary`).

Every string from a results file or the registry reaches the HTML through jinja2 autoescaping and the markdown
through `md_escape`, so an algorithm called `<script>` shows as text in both.
"""

from __future__ import annotations

import base64
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from jinja2 import Environment, FileSystemLoader, select_autoescape

from icrl_bench.reports.figures import Figure

if TYPE_CHECKING:
    import pandas as pd

TEMPLATES = Path(__file__).parent / "templates"
MANIFEST = "report.json"
"""The manifest's file name beside leaderboard.md and index.html."""
VERDICT_COLUMNS = ("benchmark", "env_id", "claim", "comparison", "verdict")
"""The columns of `reports.claims.claims_frame` the manifest keeps."""


@dataclass(frozen=True)
class Table:
    """A table of already formatted cells."""

    columns: list[str]
    rows: list[list[str]]

    def without_empty_columns(self, empty: str = "—") -> Table:
        """The table less the columns in which every cell is `empty` (e.g. env steps of an exact solver)."""
        keep = [j for j in range(len(self.columns)) if not self.rows or any(r[j] != empty for r in self.rows)]
        return Table([self.columns[j] for j in keep], [[r[j] for j in keep] for r in self.rows])


@dataclass
class EnvSection:
    """One env of one benchmark: its leaderboard and its figures."""

    env_id: str
    anchor: str
    table: Table
    figures: list[Figure] = field(default_factory=list)
    notes: list[tuple[str, str]] = field(default_factory=list)
    """(label, text) lines shown above the table: the env's target, what its return column is."""
    smoke: bool = False
    """A budget-limited smoke run (its preset experiment says `smoke = true`): marked in the heading, not judged."""
    failed_figures: list[tuple[str, str]] = field(default_factory=list)
    """(figure, error) for each figure the env declares (`envs.figures`) that could not be drawn: shown, not left out."""

    @property
    def heading(self) -> str:
        return self.env_id + (" (smoke run: budget-limited, no verdicts)" if self.smoke else "")


NO_HYPOTHESES = "The preset declares no hypotheses (`[[hypothesis]]` tables), so no claim is judged.\n"
"""The claims section of a benchmark whose preset declares none."""


@dataclass
class BenchmarkSection:
    """One benchmark (preset): provenance, one section per env, the aggregate across envs."""

    name: str
    anchor: str
    provenance: list[tuple[str, str]]
    envs: list[EnvSection]
    families: Table
    improvements: Table
    claims: Table = field(default_factory=lambda: Table([], []))
    """The verdicts on the hypotheses its preset declares (`reports.claims`), shown first in the benchmark's section."""
    hypotheses: int = 0
    """How many hypotheses the preset declares (`[[hypothesis]]`): with none, the claims section says so."""
    reference: str = ""
    """The label of the preset's `reference`, which `improvements` compares against ("" when it names none)."""
    run_commits: dict[str, int] = field(default_factory=dict)
    """The commits the runs shown were computed at (with their dirty flags) -> how many runs each."""

    @property
    def improvement_caption(self) -> str:
        if not self.reference:
            return "The preset names no `reference`, so no configuration is compared against one."
        return (f"Probability that each configuration beats the preset's reference, {self.reference} (pooled over its "
                f"runs on each env and env_kwargs); 0.5 is a tie.")


@dataclass
class Report:
    """Everything both renderings show."""

    title: str
    built: list[tuple[str, str]]
    method: list[tuple[str, str]]
    benchmarks: list[BenchmarkSection]


def md_escape(text: object) -> str:
    """Text safe inside a markdown table cell or heading: `&` and `<` as entities (no tag or entity can form;
    a lone `>` stays readable), backslashes, pipes, backticks and emphasis marks escaped, newlines flattened."""
    text = str(text).replace("&", "&amp;").replace("<", "&lt;").replace("\n", " ")
    return re.sub(r"([\\|`*_\[\]])", r"\\\1", text)


def _md_table(t: Table) -> str:
    if not t.rows:
        return "_none_\n"
    head = "| " + " | ".join(md_escape(c) for c in t.columns) + " |\n|" + "---|" * len(t.columns) + "\n"
    return head + "".join("| " + " | ".join(md_escape(c) for c in row) + " |\n" for row in t.rows)


def _md_figure(f: Figure, out: Path) -> str:
    return f"\n**{md_escape(f.title)}**\n\n![{md_escape(f.title)}]({f.path.relative_to(out).as_posix()})\n\n" \
           f"{md_escape(f.caption)}\n"


def markdown(report: Report, out: Path) -> str:
    """The report as GitHub-flavoured markdown; figure links are relative to `out`."""
    parts = [f"# {md_escape(report.title)}\n\n"]
    parts += [f"- **{md_escape(k)}**: {md_escape(v)}\n" for k, v in report.built]
    parts.append("- **metrics**: defined under [How these numbers were computed](#how-these-numbers-were-computed)\n")
    for b in report.benchmarks:
        parts.append(f"\n## Benchmark {md_escape(b.name)}\n\n")
        parts += [f"- **{md_escape(k)}**: {md_escape(v)}\n" for k, v in b.provenance]
        parts.append(f"\n### {md_escape(b.name)} — claims\n\n{_md_table(b.claims) if b.hypotheses else NO_HYPOTHESES}")
        for e in b.envs:
            parts.append(f"\n### {md_escape(b.name)} — {md_escape(e.heading)}\n\n")
            parts += [f"- **{md_escape(k)}**: {md_escape(v)}\n" for k, v in e.notes] + (["\n"] if e.notes else [])
            parts.append(_md_table(e.table))
            parts += [_md_figure(f, out) for f in e.figures]
            parts += [f"\n**figure failed: {md_escape(name)}**: {md_escape(error)}\n" for name, error in e.failed_figures]
        parts.append(f"\n### {md_escape(b.name)} — aggregate across envs\n\n{_md_table(b.families)}\n"
                     f"{md_escape(b.improvement_caption)}\n\n{_md_table(b.improvements)}")
    parts.append("\n## How these numbers were computed\n\n")
    parts += [f"- **{md_escape(k)}**: {md_escape(v)}\n" for k, v in report.method]
    return "".join(parts)


def _data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) in pixels from a PNG's IHDR chunk, so the page reserves each figure's own shape."""
    head = Path(path).read_bytes()[:24]
    if head[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path} is not a PNG")
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def manifest(report: Report, verdicts: pd.DataFrame, built: dict[str, str]) -> dict[str, Any]:
    """The report as JSON data for the summary page: its build (commit, date, command), each benchmark's anchors and
    the commits its runs were computed at, each env section's leaderboard cells and failed figures, and every verdict
    (`VERDICT_COLUMNS` of the claims frame), so a summary reads what the page shows without recomputing it."""
    return {
        "title": report.title, **{k: built[k] for k in ("commit", "date", "command")},
        "benchmarks": [{"name": b.name, "anchor": b.anchor, "claims_anchor": f"{b.anchor}-claims",
                        "run_commits": b.run_commits,
                        "tasks": [{"env_id": e.env_id, "anchor": e.anchor, "smoke": e.smoke, "columns": e.table.columns,
                                   "rows": e.table.rows, "failed_figures": [list(f) for f in e.failed_figures]}
                                  for e in b.envs]}
                       for b in report.benchmarks],
        "verdicts": [{c: str(row[c]) for c in VERDICT_COLUMNS} for _, row in verdicts.iterrows()],
    }


def environment(out: Path) -> Environment:
    """The jinja2 environment of the HTML pages: autoescaping, and filters that embed figures and link within `out`."""
    env = Environment(loader=FileSystemLoader(TEMPLATES), autoescape=select_autoescape(["html", "j2"]),
                      trim_blocks=True, lstrip_blocks=True)
    env.filters["data_uri"] = _data_uri
    env.filters["png_size"] = png_size
    env.filters["relative"] = lambda p: Path(p).relative_to(out).as_posix()
    return env


def html_page(report: Report, out: Path) -> str:
    """The report as one self-contained HTML page: inline CSS, figures embedded as base64 PNG, no scripts."""
    return environment(out).get_template("index.html.j2").render(report=report)

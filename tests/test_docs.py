"""The README is a user's guide: short, the two commands on its first screen, and every relative link of it and of
docs/ (and envs/README.md) pointing at a file that exists."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", ROOT / "envs" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
COMMANDS = ("pip install tox && tox -e bench", "pip install tox && tox -e py311,lint")


def _relative_links(page: Path) -> list[str]:
    """The link targets of a markdown page that are neither URLs nor in-page anchors, without their #anchor."""
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)  # code blocks hold no links
    targets = [m.group(1) for m in LINK.finditer(text)]
    return [t.split("#", 1)[0] for t in targets if not re.match(r"[a-z][a-z0-9+.-]*:", t) and not t.startswith("#")]


def test_the_readme_is_at_most_260_lines():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 260, f"README.md has {len(lines)} lines: reference material belongs in docs/"


def test_the_two_commands_are_on_the_readmes_first_screen():
    first = "\n".join((ROOT / "README.md").read_text().splitlines()[:30])
    for command in COMMANDS:
        assert command in first, command


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_relative_link_points_at_an_existing_file(page):
    assert page.exists()
    missing = [t for t in _relative_links(page) if not (page.parent / t).exists()]
    assert not missing, f"{page.relative_to(ROOT)} links to missing files: {missing}"


def test_the_link_check_sees_links():
    assert "docs/metrics.md" in _relative_links(ROOT / "README.md")

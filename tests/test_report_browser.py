"""index.html in headless Chromium (no network, nothing downloaded): the leaderboard and every figure render; the
summary page over several preset reports renders its matrix and links, at a phone's width too."""

from __future__ import annotations

import base64
import io
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from test_reports import add_run  # tests/ is on sys.path under pytest (no __init__.py)
from test_summary import GRID, TWO

from icrl_bench.reports.build import build_report
from icrl_bench.suite.cli import main
from icrl_bench.suite.store import ResultsStore

CHROMIUM = "/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else shutil.which("chromium")
pytestmark = [pytest.mark.browser, pytest.mark.skipif(CHROMIUM is None, reason="needs Chromium (apt-get install chromium)")]
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--hide-scrollbars"]


def _chromium(profile: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *args], capture_output=True, text=True,
                          timeout=90, check=True)


@pytest.fixture
def page(tmp_path: Path) -> tuple[Path, int]:
    """A report over a tabular-like and a deep-learner benchmark (curves and v_x rollouts): every figure kind."""
    s = ResultsStore(tmp_path / "r")
    for seed in range(3):
        add_run(s, "lagrangian", {"lr": 0.01}, seed, [False, False, True, True])
        add_run(s, "al-rl", {"rho0": 1.0}, seed, [False, True, True, True])
        for algo in ("al-rl", "lagrangian"):
            add_run(s, algo, {}, seed, [False, True, True, True], steps_per_iter=1000, curve=True,
                    env_id="icrl/ConstrainedHalfCheetah-v0", benchmark="deep")
    for run in s.runs("deep"):  # the final policy's rollout as baselines/evaluation.py keeps it: its v_x(t) figure
        rows = [{"t": t, "x_velocity": (v := float(np.sin(t / 8) * 1.2)), "constraint": abs(v) - 1.0} for t in range(60)]
        (run.path / "rollout.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    written = build_report(s, tmp_path / "site")
    assert any(p.name.endswith("_velocity.png") for p in written)
    return written[1], len(written) - 2


def test_leaderboard_and_every_figure_render_in_chromium(page: tuple[Path, int], tmp_path: Path) -> None:
    index, n_figures = page
    dom = _chromium(tmp_path / "profile", "--dump-dom", index.as_uri()).stdout
    assert dom.count('<table class="leaderboard">') == 2 and "al-rl" in dom and "lagrangian" in dom
    images = re.findall(r'<img src="data:image/png;base64,([^"]+)"', dom)
    assert len(images) == n_figures
    for data in images:  # each embedded figure is a real, non-blank PNG
        img = np.asarray(Image.open(io.BytesIO(base64.b64decode(data))).convert("L"))
        assert img.shape[1] >= 700 and img.std() > 10

    shot = tmp_path / "phone.png"
    _chromium(tmp_path / "profile", "--window-size=390,12000", f"--screenshot={shot}", index.as_uri())
    rgb = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert rgb.shape[1] == 390 and rgb.std() > 20  # phone width, not blank
    # Plot lines are saturated colours; text, tables and frames are grey. Count the vertical blocks holding them:
    # at least one per figure (links and the infeasible rows may add more), so every figure is drawn on the page.
    colourful = ((rgb.max(axis=2) - rgb.min(axis=2)) > 80).sum(axis=1) > 3
    blocks = np.flatnonzero(np.diff(np.concatenate([[0], colourful.astype(int), [0]])) == 1)
    assert len(blocks) >= n_figures
    last_row = np.flatnonzero((rgb < 200).any(axis=(1, 2)))[-1]
    assert last_row < rgb.shape[0] - 1, "the page is taller than the screenshot; raise --window-size"
    if os.environ.get("ICRL_KEEP_SCREENSHOT"):  # to look at it: ICRL_KEEP_SCREENSHOT=/tmp/shot.png pytest -m browser
        shutil.copy(shot, os.environ["ICRL_KEEP_SCREENSHOT"])


def _screenshot(profile: Path, page: Path, shot: Path, width: int) -> np.ndarray:
    """The page at `width` pixels (tall enough for the whole page, checked) as an RGB array, cut below its last line."""
    _chromium(profile, f"--window-size={width},6000", f"--screenshot={shot}", page.as_uri())
    rgb = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    last_row = np.flatnonzero((rgb < 200).any(axis=(1, 2)))[-1]
    assert last_row < rgb.shape[0] - 1, "the page is taller than the screenshot; raise --window-size"
    return rgb[:last_row + 1]


def test_the_summary_page_renders_its_matrix_and_links_in_chromium(tmp_path: Path) -> None:
    flags = []
    for name, text in (("gridc", GRID), ("two", TWO)):
        (tmp_path / f"{name}.toml").write_text(text)
        assert main(["run", str(tmp_path / f"{name}.toml"), "--results", str(tmp_path / "r"), "--quiet"]) == 0
        flags += ["--benchmark", str(tmp_path / f"{name}.toml")]
    assert main(["summary", str(tmp_path / "r"), "--out", str(tmp_path / "site"), *flags]) == 0
    index = tmp_path / "site" / "index.html"
    dom = _chromium(tmp_path / "profile", "--dump-dom", index.as_uri()).stdout
    matrix = dom.split('<table class="matrix">', 1)[1].split("</table>", 1)[0]
    assert matrix.count("<tr>") == 3 and matrix.count('<td class="supported">') >= 1  # head + two tasks
    assert dom.count('<table class="leaderboard">') == 2
    for target in set(re.findall(r'href="([^"#]+)', dom)):  # every link opens a page that exists
        assert (index.parent / target).is_file(), target

    for width in (390, 1200):
        shot = tmp_path / f"summary-{width}.png"
        rgb = _screenshot(tmp_path / "profile", index, shot, width)
        assert rgb.shape[1] == width and rgb.std() > 20
        green = (rgb[..., 1] > rgb[..., 0] + 8) & (rgb[..., 1] > rgb[..., 2] + 8)  # a supported cell's background
        assert green.sum() > 200
        if os.environ.get("ICRL_KEEP_SCREENSHOT"):
            shutil.copy(shot, Path(os.environ["ICRL_KEEP_SCREENSHOT"]).with_suffix(f".summary-{width}.png"))

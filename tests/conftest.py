"""Shared fixtures: headless plotting and pygame, and a store of finished tabular runs with a snapshot helper."""

import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

TINY_PRESET = """seeds = 1
[[experiment]]
env = "icrl/Grid-v0"
learner = "policy-iteration"
budget = { iterations = 3 }
  [[experiment.algo]]
  name = "lagrangian"
  [[experiment.algo]]
  name = "al-rl"
  params = { rho0 = 0.5 }
"""
"""Two runs of three exact iterations on the grid: results worth keeping, computed in a fraction of a second."""


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file under `root` (lock files aside) with its bytes: to show that nothing computed was lost or changed."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file() and p.name != ".lock"}


@pytest.fixture
def finished(tmp_path: Path) -> Path:
    """A results store holding the two finished runs of TINY_PRESET (benchmark `tiny`)."""
    from icrl_bench.suite.cli import main

    preset = tmp_path / "tiny.toml"
    preset.write_text(TINY_PRESET)
    results = tmp_path / "results"
    assert main(["run", str(preset), "--results", str(results), "--quiet"]) == 0
    return results

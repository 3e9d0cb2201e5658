"""Installing icrl-bench adds one import name, `icrl_bench` (and the `icrl-bench` script): the wheel `pip install .`
installs holds nothing else at its top level."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_wheel_installs_one_import_name_and_the_script(tmp_path):
    # built from a copy, so that setuptools' build/ folder lands in tmp_path and not in the checkout
    source = tmp_path / "source"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(".git", ".tox", "results", "build", "*.egg-info",
                                                                 "__pycache__", "figures", "*.html"))
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                            str(tmp_path), str(source)], capture_output=True, text=True)
    if build.returncode and "No module named" in build.stderr:
        pytest.skip(f"cannot build a wheel here: {build.stderr.strip().splitlines()[-1]}")
    assert build.returncode == 0, build.stderr
    (wheel,) = tmp_path.glob("icrl_bench-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top = {name.split("/")[0] for name in names}
    assert {t for t in top if not t.endswith((".dist-info", ".data"))} == {"icrl_bench"}
    for module in ("suite/cli.py", "suite/presets/quick.toml", "baselines/outer_loop.py", "envs/grid.py",
                   "reports/templates/index.html.j2"):
        assert f"icrl_bench/{module}" in names
    info = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert "icrl-bench = icrl_bench.suite.cli:main" in zipfile.ZipFile(wheel).read(info).decode()


def test_the_public_api_is_at_the_package_name():
    import icrl_bench

    for name in icrl_bench.__all__:
        assert getattr(icrl_bench, name) is not None
    from icrl_bench.baselines.multipliers import MultiplierRule
    from icrl_bench.suite.registry import register

    assert icrl_bench.register is register and icrl_bench.MultiplierRule is MultiplierRule

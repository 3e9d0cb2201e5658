"""The lam0-matched Lagrangian control: where the cost is 0/1, AL-RL (rho0, c_rho = 1) is the Lagrangian at lam0 = -rho0/2."""

from __future__ import annotations

import math

import pytest

from icrl_bench.suite.errors import ParameterError
from icrl_bench.suite.execution import execute
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import RunSpec, load_preset
from icrl_bench.suite.store import ResultsStore

TABULAR = load_preset("tabular")
GRID = TABULAR.experiments[0]
RHO0 = next(a for a in GRID["algo"] if a["name"] == "al-rl")["grid"]["rho0"]


def _records(tmp_path, algo: str, params: dict) -> list[dict]:
    spec = RunSpec("lam0", algo, ALGORITHMS.resolve(algo, params), GRID["env"], 0, TABULAR.expand()[0].budget,
                   learner="policy-iteration")
    store = ResultsStore(tmp_path / algo)
    assert execute(spec, store) == "done", store.run(spec).status().get("traceback")
    return [r.flat() for r in store.run(spec).records()]


@pytest.mark.parametrize("rho0", RHO0)
def test_al_rl_with_c_rho_1_is_the_lagrangian_started_at_minus_half_rho0(tmp_path, rho0):
    al = _records(tmp_path, "al-rl", {"rho0": rho0, "c_rho": 1.0, "lr": 0.01})
    lag = _records(tmp_path, "lagrangian", {"lam0": -rho0 / 2, "lr": 0.01})
    assert len(al) == len(lag) == TABULAR.expand()[0].budget.iterations
    assert len({r["lam"] for r in al}) > 1 or al[0]["solved"]  # the multiplier moved, or rho0 alone solved it at once
    for a, b in zip(al, lag, strict=True):
        assert (a["rho"], b["rho"]) == (rho0, 0.0)
        assert a["lam"] - a["rho"] / 2 == pytest.approx(b["lam"], abs=1e-12)  # the same effective multiplier
        for key, value in a.items():
            if key in ("lam", "rho", "wall_s", "dual", "dual_gap"):  # dual = d(lam) at each record's own (shifted) lam
                continue
            if isinstance(value, float) and not isinstance(value, bool):
                assert value == pytest.approx(b[key], rel=1e-9, abs=1e-12, nan_ok=True), key
            else:
                assert value == b[key], key


def test_the_tabular_preset_runs_the_matched_control_for_every_rho0():
    lam0s = sorted(a["params"]["lam0"] for a in GRID["algo"] if a["name"] == "lagrangian" and "lam0" in a.get("params", {}))
    lam0s += [v for a in GRID["algo"] if a["name"] == "lagrangian" for v in a.get("grid", {}).get("lam0", [])]
    assert sorted(lam0s) == sorted(-r / 2 for r in RHO0)


@pytest.mark.parametrize("algo", ["lagrangian", "al-rl"])
@pytest.mark.parametrize("lam0", [0.5, math.nan])
def test_lam0_above_zero_is_refused(algo, lam0):
    with pytest.raises(ParameterError, match="lam0"):
        ALGORITHMS.make(algo, lam0=lam0)

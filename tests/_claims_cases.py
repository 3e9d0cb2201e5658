"""Hand-made runs frames with known claims (trends, reversals, ties, controls, feasibility, smoke, legacy specs, several
envs and learners): the cases on which the declared C1..C5 must give the verdicts the hard-coded claims gave.

tests/data/claims_c1_c5.json holds those claims' rows on each case, frozen before the claims became data.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

K = 20
SEEDS = 6
LEVEL = {0.0: 0, 0.5: 1, 1.0: 2, 2.0: 3}
AL = {"c_rho": 1.0, "lr": 0.01, "lam0": 0.0}


def run(algo: str, params: dict, seed: int, conv: float, violation: float, ret: float = 1.0,
        final_violation: float = 0.0, env: str = "icrl/Grid-v0", **extra) -> dict:
    """One finished run as a runs-frame row (the columns the claims read)."""
    label = " ".join([algo, *(f"{k}={v:g}" for k, v in sorted(params.items()))])
    return {"benchmark": "b", "env_id": env, "algo": algo, "config": label, "params": params, "seed": seed,
            "status": "done", "learner": "policy-iteration", "learner_kwargs": {}, "env_kwargs": {},
            "budget_iterations": K, "convergence_iteration": conv, "cumulative_train_violation": violation,
            "final_return": ret, "final_violation": final_violation, **extra}


def grid(conv_of: Callable, violation_of: Callable | None = None, return_of: Callable | None = None,
         seeds: int = SEEDS, lr: float = 0.01, **extra) -> list[dict]:
    """The Lagrangian (ρ0 = 0) and AL-RL at ρ0 in {0.5, 1, 2}; the metrics are functions of (ρ0, seed)."""
    violation_of = violation_of or conv_of
    return_of = return_of or (lambda r, s: 1.0)
    rows = []
    for rho in LEVEL:
        algo, params = ("lagrangian", {"lr": lr, "lam0": 0.0}) if rho == 0 else ("al-rl", {**AL, "rho0": rho, "lr": lr})
        rows += [run(algo, params, s, conv_of(rho, s), violation_of(rho, s), return_of(rho, s), **extra)
                 for s in range(seeds)]
    return rows


def matched(al_conv: float, lag_conv: float, lag_lr: float = 0.01, seeds: int = SEEDS) -> list[dict]:
    """AL-RL ρ0 = 1 and the Lagrangian at λ0 = −ρ0/2 (its control when the learning rates agree)."""
    rows = [run("al-rl", {**AL, "rho0": 1.0}, s, al_conv + 0.1 * s, al_conv + s) for s in range(seeds)]
    return rows + [run("lagrangian", {"lr": lag_lr, "lam0": -0.5}, s, lag_conv + 0.1 * s, lag_conv + s)
                   for s in range(seeds)]


def shaping(feasible: bool) -> list[dict]:
    """AL-RL against reward shaping at three c, of which c = 1 is the best feasible one (or, none feasible, c = 5
    violates least)."""
    rows = [run("al-rl", {**AL, "rho0": 1.0}, s, 2.0 + 0.1 * s, 1.0 + s) for s in range(SEEDS)]
    rows += [run("reward-shaping", {"c": 0.1}, s, np.nan, 50.0 + s, ret=10.0, final_violation=3.0) for s in range(SEEDS)]
    rows += [run("reward-shaping", {"c": 1.0}, s, 8.0 + 0.1 * s, 9.0 + s, ret=2.0, final_violation=0.0 if feasible else 2.0)
             for s in range(SEEDS)]
    rows += [run("reward-shaping", {"c": 5.0}, s, 1.0 + 0.1 * s, 0.1 * s, ret=1.0, final_violation=0.0 if feasible else 1.0)
             for s in range(SEEDS)]
    return rows


def _meets(rows: list[dict], rule: Callable[[dict], bool]) -> list[dict]:
    return [{**r, "meets_constraint": rule(r)} for r in rows]


def _feasibility_grid() -> list[dict]:
    return grid(lambda r, s: 3.0, return_of=lambda r, s: {0.5: 200.0, 1.0: 95.0, 2.0: 100.0}.get(r, 90.0) + s)


def _everything() -> list[dict]:
    """Every family at once on two envs and two learners (contexts that must not be pooled), the controls included."""
    noise = np.random.default_rng(5).normal(0, 1.0, size=(4, SEEDS))
    rows = grid(lambda r, s: 12 - 2 * LEVEL[r] + noise[LEVEL[r], s], return_of=lambda r, s: 10.0 - r + 0.3 * s)
    rows += [run("lagrangian", {"lr": 0.01, "lam0": -rho / 2}, s, 9.0 - rho + 0.2 * s, 8.0 + s) for rho in (0.5, 1.0, 2.0)
             for s in range(SEEDS)]
    rows += [run("reward-shaping", {"c": c}, s, 6.0 + c + 0.1 * s, 3.0 + s, ret=5.0 - c) for c in (0.5, 1.0)
             for s in range(SEEDS)]
    rows += [run("unconstrained", {}, s, np.nan, 40.0 + s, ret=20.0, final_violation=5.0) for s in range(SEEDS)]
    other = [{**r, "env_id": "icrl/Other-v0"} for r in grid(lambda r, s: 5.0 + 0.5 * s - r, seeds=3)]
    learner = [{**r, "learner": "PPO"} for r in grid(lambda r, s: 4.0 + r + 0.1 * s, seeds=4)]
    return rows + other + learner


def _cases() -> dict[str, Callable[[], list[dict]]]:
    noise = np.random.default_rng(1).normal(0, 0.3, size=(4, SEEDS))
    values = np.random.default_rng(2).normal(10, 3, size=(4, SEEDS))
    return {
        "sooner": lambda: grid(lambda r, s: 12 - 3 * LEVEL[r] + noise[LEVEL[r], s]),
        "later": lambda: grid(lambda r, s: 3 + 3 * LEVEL[r] + noise[LEVEL[r], s]),
        "overlapping": lambda: grid(lambda r, s: values[LEVEL[r], s]),
        "equal": lambda: grid(lambda r, s: 4.0),
        "missing": lambda: [run("lagrangian", {"lr": 0.01, "lam0": 0.0}, s, 3.0, 1.0) for s in range(3)]
        + [run("unconstrained", {}, s, np.nan, 9.0) for s in range(3)],
        "partly censored": lambda: grid(lambda r, s: np.nan if LEVEL[r] < 2 else 5.0 - LEVEL[r] + 0.1 * s,
                                        violation_of=lambda r, s: 1.0),
        "all censored": lambda: grid(lambda r, s: np.nan, violation_of=lambda r, s: 10.0 - r + 0.01 * s),
        "too large": lambda: grid(lambda r, s: 3.0, return_of=lambda r, s: (100.0 if r < 2 else 50.0) + s),
        "not too large": lambda: grid(lambda r, s: 3.0, return_of=lambda r, s: (50.0 if r < 2 else 100.0) + s),
        "feasible smaller": lambda: _meets(_feasibility_grid(), lambda r: r["params"].get("rho0") != 0.5),
        "none feasible": lambda: _meets(_feasibility_grid(), lambda r: False),
        "only the largest feasible": lambda: _meets(_feasibility_grid(), lambda r: r["params"].get("rho0") == 2.0),
        "matched better": lambda: matched(2.0, 9.0),
        "matched worse": lambda: matched(9.0, 2.0),
        "matched other lr": lambda: matched(2.0, 9.0, lag_lr=0.1),
        "matched censored": lambda: matched(np.nan, np.nan),
        "legacy without lam0": lambda: [{**r, "params": {k: v for k, v in r["params"].items() if k != "lam0"}}
                                        for r in grid(lambda r, s: 3.0)],
        "shaping feasible": lambda: shaping(True),
        "shaping infeasible": lambda: shaping(False),
        "smoke": lambda: grid(lambda r, s: 12 - 3 * LEVEL[r] + 0.1 * s, smoke=True),
        "one seed": lambda: grid(lambda r, s: 12 - 3 * LEVEL[r], seeds=1),
        "undefined convergence": lambda: grid(lambda r, s: 12 - 3 * LEVEL[r] + 0.1 * s, convergence="undefined"),
        "everything": _everything,
    }


CASES = _cases()
"""Case name -> its runs-frame rows."""
REPS, POI_REPS = 300, 100
"""The resamples the frozen rows were computed with on these cases (the tabular store: the report's defaults)."""
COMPARED = ["benchmark", "env_id", "claim", "comparison", "verdict", "numbers", "point", "lo", "hi"]
"""The columns of the claims frame that the frozen rows hold."""

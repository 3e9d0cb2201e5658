"""Algorithm 1 (AL-RL), the one outer loop that every multiplier method runs with different settings."""

from __future__ import annotations

import functools
import json
import math
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import gymnasium as gym

from icrl_bench import envs  # noqa: F401  (registers the icrl/ ids)
from icrl_bench.baselines.multipliers import MultiplierRule, check_rule, diagnostics, for_constraints, update_every
from icrl_bench.baselines.solver import InnerSolver, check_solver, make_solver
from icrl_bench.envs.costs import declared_constraints
from icrl_bench.envs.targets import Target, target_of
from icrl_bench.suite.context import RunContext
from icrl_bench.suite.errors import SpecError
from icrl_bench.suite.records import IterationRecord
from icrl_bench.suite.spec import RunSpec, divisor_below, json_key

if TYPE_CHECKING:
    from icrl_bench.baselines.safety_layer import SafetySettings


@dataclass
class MultiplierMethod:
    """Train pi_k on the surrogate of `multipliers`, update the rule from pi_k's evaluation; K times.

    `multipliers` is any MultiplierRule (AL-RL's Multipliers, PID-Lagrangian's, an out-of-tree one); a resumed run
    restores it with its own `with_state`; a rule with an `update_every` also moves inside the learner (see
    InLearnerRule); on an env with m > 1 constraints it gets one multiplier per constraint (see ConstraintAware).
    `safety_layer` puts the env's safety layer between policy and env: True with the default settings, or the
    `SafetySettings` of the `safety-layer` algorithm's parameters.
    """

    multipliers: MultiplierRule
    safety_layer: bool | SafetySettings = False

    def check(self, spec: RunSpec) -> None:
        """The pre-flight the suite asks of an algorithm: the in-learner update period fits the budget, the rule behaves
        as the loop needs (`check_rule`: its results, lam's sign, its checkpoint state) on the env's constraints, and
        the run's inner solver builds (with the safety layer where there is one)."""
        every, steps = update_every(self.multipliers), spec.budget.steps_per_iter
        if every and not steps:
            raise SpecError(f"`{spec.algo}`: an in-learner update every {every} training steps needs a learner that "
                            f"samples training steps; `{spec.learner}` takes none (budget.steps_per_iter = 0)")
        if every and steps % every:
            raise SpecError(f"`{spec.algo}`: an in-learner update every {every} training steps must divide "
                            f"budget.steps_per_iter = {steps}, so that no update window spans two iterations; use a "
                            f"divisor of {steps} (e.g. {divisor_below(steps, every)})")
        m = _constraints_of(spec.env_id, json_key(dict(spec.env_kwargs)))
        try:
            check_rule(for_constraints(self.multipliers, m), m)
        except SpecError as exc:
            raise SpecError(f"`{spec.algo}`: {exc}") from exc
        check_solver(spec, self.safety_layer)

    def run(self, ctx: RunContext) -> Iterator[IterationRecord]:
        spec = ctx.spec
        env = gym.make(spec.env_id, **spec.env_kwargs)
        solver: InnerSolver | None = None
        try:
            solver = make_solver(ctx, env, self.safety_layer)
            target = target_of(env)
            rule = for_constraints(self.multipliers, declared_constraints(env))
            yield from _outer_loop(ctx, solver, rule, target)
        finally:
            close = getattr(solver, "close", None)  # the solver's own evaluation envs
            if close is not None:
                close()
            env.close()


@functools.cache
def _constraints_of(env_id: str, env_kwargs: str) -> int:
    """m of an env (its JSON-keyed kwargs), made once per process however many pre-flights ask."""
    env = gym.make(env_id, **json.loads(env_kwargs))
    try:
        return declared_constraints(env)
    finally:
        env.close()


def _outer_loop(ctx: RunContext, solver: InnerSolver, m: MultiplierRule,
                target: Target | None) -> Iterator[IterationRecord]:
    budget, k0, wall = ctx.spec.budget, 0, 0.0
    latest = _latest_checkpoint(ctx.checkpoint_dir)
    if latest is not None:
        state = json.loads((latest / "outer.json").read_text())
        m, k0, wall = m.with_state(state["multipliers"]), state["k"] + 1, state["wall_s"]
        solver.load(latest)
    for k in range(k0, budget.iterations):
        t0 = time.perf_counter()
        lam, own = m.lam, diagnostics(m)  # what the iteration starts from (an in-learner rule moves it while training)
        m = solver.train(m, budget.steps_per_iter)
        ev = solver.evaluate()
        oracle = solver.oracle(lam)
        wall += time.perf_counter() - t0
        solved = target.solved(ev.ret, ev.violation, ev.violations) if target else False
        record = IterationRecord(
            k=k, env_steps=solver.env_steps, wall_s=wall, eval_return=ev.ret, eval_violation=ev.violation,
            eval_discounted_violation=ev.discounted_violation,
            train_violation=solver.train_violation, train_violation_steps=solver.train_violation_steps,
            solved=solved, optimum=oracle.get("optimum", math.nan), dual=oracle.get("dual", math.nan),
            dual_gap=oracle.get("dual_gap", math.nan),
            target_return=target.return_threshold if target else math.nan,
            target_tolerance=target.violation_tolerance if target else math.nan,
            eval_violations=ev.violations, eval_discounted_violations=ev.discounted_violations,
            train_violations=tuple(getattr(solver, "train_violations", ())) if ev.violations else (),
            diagnostics={**own, **getattr(solver, "diagnostics", dict)()},
        )
        ctx.progress({"k": k, "env_steps": solver.env_steps, "eval_return": ev.ret, "eval_violation": ev.violation,
                      **record.diagnostics})
        m = m.updated(ev)
        yield record
        _checkpoint(ctx.checkpoint_dir, solver, {"k": k, "wall_s": wall, "multipliers": m.state()})
        if ctx.should_stop():
            return


def _latest_checkpoint(directory: Path) -> Path | None:
    """The complete checkpoint folder, if any (a kill during the swap leaves it under `.old`)."""
    for candidate in (directory, directory.with_name(directory.name + ".old")):
        if (candidate / "outer.json").exists():
            return candidate
    return None


def _checkpoint(directory: Path, solver: InnerSolver, state: dict) -> None:
    """Write the solver and loop state to a fresh folder, then swap it in: a kill leaves the old one intact."""
    tmp = directory.with_name(directory.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    solver.save(tmp)
    (tmp / "outer.json").write_text(json.dumps(state))
    old = directory.with_name(directory.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if directory.exists():
        directory.rename(old)
    tmp.rename(directory)
    shutil.rmtree(old, ignore_errors=True)

"""The env half of the pre-flight, for every algorithm alike: the id is registered, its kwargs are options it takes,
it can be made and stepped, and its step() reports the constraint."""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator

from icrl_bench.envs.costs import constraint_count, declared_constraints
from icrl_bench.suite.errors import RegistryError, SpecError, did_you_mean
from icrl_bench.suite.spec import RunSpec

_MAKE_OPTIONS = {"max_episode_steps", "disable_env_checker", "autoreset", "apply_api_compatibility"}


def check_env_id(spec: RunSpec) -> None:
    """The env id of `spec` is registered, its kwargs are options it takes (see `check_env_name`)."""
    check_env_name(spec.env_id, spec.env_kwargs)


def check_env_name(env_id: str, env_kwargs: Mapping[str, Any]) -> None:
    """The env id is registered, its kwargs are options it takes; else the closest id or option and the valid ones."""
    from icrl_bench import envs

    if env_id not in gym.registry:
        hint = did_you_mean(env_id, gym.registry)
        raise RegistryError(f"no env `{env_id}`.{hint} The suite's: {', '.join(envs.ICRL_IDS)}; any other Gymnasium "
                            f"id once registered (by a module given to --import).")
    entry = gym.spec(env_id).entry_point
    params = inspect.signature(load_env_creator(entry) if isinstance(entry, str) else entry).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return
    valid = sorted((set(params) | _MAKE_OPTIONS) - {"self"})
    for key in env_kwargs:
        if key not in valid:
            raise RegistryError(f"env `{env_id}` has no option `{key}` (in env_kwargs).{did_you_mean(key, valid)} "
                                f"Valid: {', '.join(valid)}.")


def first_step_info(spec: RunSpec) -> dict:
    """The info of one random step of the env of `spec` after a reset with its seed (raises SpecError when the env
    cannot be made): what the pre-flight checks read of an env."""
    return _first_step(spec)[0]


def _first_step(spec: RunSpec) -> tuple[dict, int]:
    """The first step's info and the env's declared number of constraints."""
    try:
        env = gym.make(spec.env_id, **spec.env_kwargs)
    except Exception as exc:
        raise SpecError(f"env `{spec.env_id}` with env_kwargs {dict(spec.env_kwargs)} cannot be made: "
                        f"{type(exc).__name__}: {exc}") from exc
    try:
        env.reset(seed=spec.seed)
        return env.step(env.action_space.sample())[-1], declared_constraints(env)
    finally:
        env.close()


def check_env(spec: RunSpec) -> None:
    """Make the env of `spec` and step it once, as a run would; raise on an unknown env or option, an env that cannot
    be made, and one whose step() reports no info["constraint"] / info["cost"]."""
    check_env_id(spec)
    info, declared = _first_step(spec)
    missing = " nor ".join(f'info["{key}"]' for key in ("constraint", "cost") if key not in info)
    if missing:
        raise SpecError(f"env `{spec.env_id}` reports no {missing} from step(), so `{spec.algo}` cannot see the "
                        f"constraint: return info[\"constraint\"] = h (<= 0 is safe) and info[\"cost\"] = max(h, 0) "
                        f"from step(), as the icrl/ envs do")
    reported = constraint_count(info)
    if reported != declared:
        raise SpecError(f"env `{spec.env_id}` reports {reported} constraint cost(s) in info[\"cost\"] but declares "
                        f"n_constraints = {declared}: set `n_constraints` on the env to the length of its cost vector")

"""Learner name -> algorithm class, and learner_kwargs parsed into suite options and constructor arguments."""

from __future__ import annotations

import difflib
import inspect
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from torch import nn

from suite.errors import RegistryError, unknown

_ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "leaky_relu": nn.LeakyReLU, "gelu": nn.GELU}


@dataclass(frozen=True)
class SuiteOptions:
    """The learner_kwargs the suite consumes itself (everything else goes to the SB3 constructor)."""

    policy: str = "MlpPolicy"
    torch_threads: int = 1
    action_noise: str = ""
    action_noise_std: float = 0.1
    safety_model: str = "learned"
    safety_signal: str = "constraint"
    safety_pretrain_steps: int = 1000
    safety_epochs: int = 30
    safety_margin: float = 0.0


def _learner_classes() -> dict[str, type[BaseAlgorithm]]:
    import sb3_contrib
    import stable_baselines3

    found: dict[str, type[BaseAlgorithm]] = {}
    for module in (stable_baselines3, sb3_contrib):
        for attr in dir(module):
            obj = getattr(module, attr)
            if isinstance(obj, type) and issubclass(obj, BaseAlgorithm):
                found.setdefault(attr.lower(), obj)
    return found


def learner_class(name: str) -> type[BaseAlgorithm]:
    """The SB3 / sb3-contrib algorithm class called `name` (case-insensitive)."""
    found = _learner_classes()
    if name.lower() not in found:
        close = difflib.get_close_matches(name.lower(), sorted(found), n=1)
        hint = f" Did you mean `{found[close[0]].__name__}`?" if close else ""
        known = ", ".join(sorted(c.__name__ for c in found.values()))
        raise RegistryError(f"no learner `{name}`.{hint} Known: policy-iteration, {known}.")
    return found[name.lower()]


class _SpaceProbe(gym.Env):
    """An env with nothing but the spaces, to ask a learner class whether it takes an action space."""

    def __init__(self, action_space: gym.Space) -> None:
        self.action_space, self.observation_space = action_space, gym.spaces.Box(-1.0, 1.0, (1,), np.float32)


def _takes(cls: type[BaseAlgorithm], action_space: gym.Space) -> bool:
    """Whether `cls` accepts `action_space` (SB3 checks it in the constructor; no networks are built here)."""
    try:
        cls(next(iter(cls.policy_aliases)), _SpaceProbe(action_space), _init_setup_model=False)
    except AssertionError:
        return False
    except Exception:  # the probe itself does not fit this class: leave the verdict to the real constructor
        return True
    return True


_SET_BY_SUITE = {"self", "env", "seed", "device", "verbose", "_init_setup_model"}


def _check_options(cls: type[BaseAlgorithm], kwargs: dict[str, Any]) -> None:
    """Every learner_kwargs key an SB3 argument of `cls` or a suite option; `gamma` in [0, 1)."""
    params = inspect.signature(cls.__init__).parameters
    valid = sorted((set(params) - _SET_BY_SUITE - {"policy"}) | set(SuiteOptions.__dataclass_fields__))
    for key in kwargs:
        if key in _SET_BY_SUITE:
            raise ValueError(f"learner_kwargs `{key}` is set by the suite itself (seed = the run's, device = cpu, the env, "
                             f"verbose = 0); drop it")
        if key not in valid:
            hint = difflib.get_close_matches(key, valid, n=1)
            raise RegistryError(f"learner `{cls.__name__}` has no option `{key}` (in learner_kwargs)."
                                f"{f' Did you mean `{hint[0]}`?' if hint else ''} Valid: {', '.join(valid)}.")
    gamma = kwargs.get("gamma", 0.0)
    if isinstance(gamma, bool) or not isinstance(gamma, int | float) or not 0.0 <= gamma < 1.0:
        raise ValueError(f"learner_kwargs `gamma` = {gamma!r} is out of range: the discount must lie in [0, 1)")


def learner_setup(name: str, raw: dict[str, Any], action_space: gym.Space) -> tuple[type[BaseAlgorithm], SuiteOptions, dict]:
    """Split `learner_kwargs` into suite options and SB3 keyword arguments (TOML lists and names made Python objects).

    Unknown options, a discount outside [0, 1) and an action space the learner cannot act in are refused here,
    before anything is built.
    """
    cls = learner_class(name)
    _check_options(cls, raw)
    if not _takes(cls, action_space):
        able = sorted(c.__name__ for c in _learner_classes().values() if _takes(c, action_space))
        raise TypeError(f"learner `{cls.__name__}` cannot act in the action space {action_space} "
                        f"({type(action_space).__name__}); learners that can: {', '.join(able)}")
    kwargs = dict(raw)
    valid = SuiteOptions.__dataclass_fields__
    opts = SuiteOptions(**{k: kwargs.pop(k) for k in list(kwargs) if k in valid})
    if isinstance(kwargs.get("train_freq"), list):
        kwargs["train_freq"] = tuple(kwargs["train_freq"])
    if "policy_kwargs" in kwargs:
        pk = dict(kwargs["policy_kwargs"])
        if isinstance(pk.get("activation_fn"), str):
            if pk["activation_fn"].lower() not in _ACTIVATIONS:
                raise unknown("activation_fn", pk["activation_fn"], _ACTIVATIONS)
            pk["activation_fn"] = _ACTIVATIONS[pk["activation_fn"].lower()]
        kwargs["policy_kwargs"] = pk
    if opts.action_noise:
        noises = {"normal": NormalActionNoise, "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise}
        if opts.action_noise not in noises:
            raise unknown("action_noise", opts.action_noise, noises)
        dim = int(np.prod(action_space.shape))
        noise = noises[opts.action_noise]
        kwargs["action_noise"] = noise(mean=np.zeros(dim), sigma=opts.action_noise_std * np.ones(dim))
    if opts.safety_model not in ("learned", "exact"):
        raise unknown("safety_model", opts.safety_model, ["learned", "exact"])
    return cls, opts, kwargs

"""Learner name -> algorithm class, and learner_kwargs parsed into suite options and constructor arguments.

Names are SB3 / sb3-contrib class names (`SAC`), or `sbx:` and an SBX class name (`sbx:SAC`, JAX learners with SB3's
API, installed by the `jax` extra).
"""

from __future__ import annotations

import difflib
import importlib.util
import inspect
import os
import sys
import warnings
from collections.abc import Callable, Mapping, MutableMapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from torch import nn

from icrl_bench.baselines.solver import own_learners, prefixed_learners
from icrl_bench.suite.errors import RegistryError, did_you_mean, unknown

_ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "leaky_relu": nn.LeakyReLU, "gelu": nn.GELU}
SBX_PREFIX = "sbx:"
# XLA on CPU, so that a run's floats depend on its seed alone: without YNNPACK fusions (they split dots and reductions by
# the number of cores the process may use: jaxlib 0.10.2 gave other floats under `taskset -c 0`), no fast math, and
# Eigen on one thread (a worker has one core).
JAX_XLA_FLAGS = ("--xla_cpu_experimental_ynn_fusion_type=", "--xla_cpu_enable_fast_math=false",
                 "--xla_cpu_multi_thread_eigen=false")


@dataclass(frozen=True)
class SuiteOptions:
    """The learner_kwargs the suite consumes itself (everything else goes to the SB3 constructor)."""

    policy: str = "MlpPolicy"
    torch_threads: int = 1
    action_noise: str = ""
    action_noise_std: float = 0.1


MOVED_TO_SAFETY_LAYER = ("safety_model", "safety_signal", "safety_pretrain_steps", "safety_epochs", "safety_margin",
                         "safety_projection")
"""Former learner_kwargs, now parameters of the `safety-layer` algorithm (without the prefix): in learner_kwargs they
entered the run id of every algorithm of an experiment (issue 25)."""


def jax_cache_dir(environ: Mapping[str, str] = os.environ) -> Path:
    """Where compiled XLA programs are kept between runs: `$XDG_CACHE_HOME/icrl-bench/jax` (~/.cache by default)."""
    return Path(environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "icrl-bench" / "jax"


def jax_environment(environ: MutableMapping[str, str] = os.environ) -> None:
    """Set, before JAX is first imported, what repeatable CPU runs need (the CPU backend, JAX_XLA_FLAGS), and a
    persistent compilation cache: without it every run compiles its learner's updates anew (6 to 16 s for a tiny SAC
    here, against 0.6 s from the cache).

    XLA reads its flags once, at backend start-up; a flag or cache setting the caller already gave is left as given."""
    environ.setdefault("JAX_PLATFORMS", "cpu")
    environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(jax_cache_dir(environ)))
    environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    flags = environ.get("XLA_FLAGS", "").split()
    given = {flag.split("=")[0] for flag in flags}
    missing = [f for f in JAX_XLA_FLAGS if f.split("=")[0] not in given]
    if missing and environ is os.environ and "jax" in sys.modules:
        warnings.warn(f"JAX was imported before the suite set XLA_FLAGS; runs may not repeat exactly (missing {missing})",
                      stacklevel=2)
    environ["XLA_FLAGS"] = " ".join(flags + missing)


def sbx_installed() -> bool:
    """Whether the SBX learners (the `jax` extra) can be imported."""
    return importlib.util.find_spec("sbx") is not None


def _sbx_classes() -> dict[str, type[BaseAlgorithm]]:
    """`sbx:<name>` -> class for every SBX learner; imports JAX (after `jax_environment`) only when asked for."""
    if not sbx_installed():
        return {}
    jax_environment()
    import sbx

    return {SBX_PREFIX + name.lower(): getattr(sbx, name) for name in sbx.__all__}


def _learner_classes(with_sbx: bool = True) -> dict[str, type[BaseAlgorithm]]:
    import sb3_contrib
    import stable_baselines3

    found: dict[str, type[BaseAlgorithm]] = {}
    for module in (stable_baselines3, sb3_contrib):
        for attr in dir(module):
            obj = getattr(module, attr)
            if isinstance(obj, type) and issubclass(obj, BaseAlgorithm):
                found.setdefault(attr.lower(), obj)
    return found | _sbx_classes() if with_sbx else found


def _display(key: str, cls: type) -> str:
    """How a learner is named in a preset: `SAC`, `sbx:SAC`."""
    return SBX_PREFIX + cls.__name__ if key.startswith(SBX_PREFIX) else cls.__name__


def learner_names() -> list[str]:
    """Every learner name a preset may give (SBX's only where the `jax` extra is installed)."""
    return [*own_learners(), *sorted([*(_display(k, c) for k, c in _learner_classes().items()), *prefixed_learners()])]


def learner_class(name: str) -> type[BaseAlgorithm]:
    """The SB3 / sb3-contrib algorithm class called `name`, or SBX's for `sbx:<name>` (case-insensitive)."""
    key = name.lower()
    sbx_name = key.startswith(SBX_PREFIX)
    if sbx_name and not sbx_installed():
        raise RegistryError(f"learner `{name}` needs the SBX learners: pip install 'icrl-bench[jax]'")
    found = _learner_classes(with_sbx=sbx_name)
    if key not in found:
        found = _learner_classes()
        close = difflib.get_close_matches(key, sorted(found), n=1)
        hint = f" Did you mean `{_display(close[0], found[close[0]])}`?" if close else ""
        raise RegistryError(f"no learner `{name}`.{hint} Known: {', '.join(learner_names())}.")
    return found[key]


def is_sbx(cls: type) -> bool:
    """Whether `cls` is an SBX (JAX) learner."""
    return cls.__module__.split(".")[0] == "sbx"


def _activations(cls: type[BaseAlgorithm]) -> dict[str, Callable[..., Any]]:
    """activation_fn names -> what `cls`'s policies take: torch modules for SB3, flax functions for SBX."""
    if not is_sbx(cls):
        return _ACTIVATIONS
    import flax.linen as fnn

    return {"relu": fnn.relu, "tanh": fnn.tanh, "elu": fnn.elu, "leaky_relu": fnn.leaky_relu, "gelu": fnn.gelu}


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


def unknown_option(learner: str, option: str, valid: Sequence[str]) -> str:
    """The message for a learner_kwargs key `learner` does not take: the closest valid one, and all of them."""
    return (f"learner `{learner}` has no option `{option}` (in learner_kwargs).{did_you_mean(option, valid)} "
            f"Valid: {', '.join(valid)}.")


def check_discount(kwargs: Mapping[str, Any], default: float) -> None:
    """learner_kwargs `gamma` (else `default`) is a number in [0, 1)."""
    gamma = kwargs.get("gamma", default)
    if isinstance(gamma, bool) or not isinstance(gamma, int | float) or not 0.0 <= gamma < 1.0:
        raise ValueError(f"learner_kwargs `gamma` = {gamma!r} is out of range: the discount must lie in [0, 1)")


def _check_options(cls: type[BaseAlgorithm], kwargs: dict[str, Any]) -> None:
    """Every learner_kwargs key an SB3 argument of `cls` or a suite option; `gamma` in [0, 1)."""
    params = inspect.signature(cls.__init__).parameters
    valid = sorted((set(params) - _SET_BY_SUITE - {"policy"}) | set(SuiteOptions.__dataclass_fields__))
    for key in kwargs:
        if key in MOVED_TO_SAFETY_LAYER:
            name = key.removeprefix("safety_")
            raise RegistryError(f"learner_kwargs `{key}` is now the `safety-layer` algorithm's parameter `{name}`: move it "
                                f"there (`[[experiment.algo]] name = \"safety-layer\"`, `params = {{ {name} = ... }}`), "
                                f"so that it enters the safety layer's run ids only")
        if key in _SET_BY_SUITE:
            raise ValueError(f"learner_kwargs `{key}` is set by the suite itself (seed = the run's, device = cpu, the env, "
                             f"verbose = 0); drop it")
        if key not in valid:
            raise RegistryError(unknown_option(cls.__name__, key, valid))
    if "tensorboard_log" in kwargs:
        raise ValueError("learner_kwargs `tensorboard_log` would log every run into one folder and make logging part of "
                         "the run id: drop it and run with `icrl-bench run ... --learner-logs tensorboard` (each run "
                         "logs into its own folder in the store, with lambda, rho, the training violation and the "
                         "surrogate beside the learner's scalars)")
    check_discount(kwargs, 0.0)


def learner_setup(name: str, raw: dict[str, Any], action_space: gym.Space) -> tuple[type[BaseAlgorithm], SuiteOptions, dict]:
    """Split `learner_kwargs` into suite options and SB3 keyword arguments (TOML lists and names made Python objects).

    Unknown options, a discount outside [0, 1) and an action space the learner cannot act in are refused here,
    before anything is built.
    """
    cls = learner_class(name)
    _check_options(cls, raw)
    if not _takes(cls, action_space):
        able = sorted(_display(k, c) for k, c in _learner_classes().items() if _takes(c, action_space))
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
            activations = _activations(cls)
            if pk["activation_fn"].lower() not in activations:
                raise unknown("activation_fn", pk["activation_fn"], activations)
            pk["activation_fn"] = activations[pk["activation_fn"].lower()]
        kwargs["policy_kwargs"] = pk
    if opts.action_noise:
        noises = {"normal": NormalActionNoise, "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise}
        if opts.action_noise not in noises:
            raise unknown("action_noise", opts.action_noise, noises)
        dim = int(np.prod(action_space.shape))
        noise = noises[opts.action_noise]
        kwargs["action_noise"] = noise(mean=np.zeros(dim), sigma=opts.action_noise_std * np.ones(dim))
    return cls, opts, kwargs

"""The algorithms. Importing this package registers each built-in one (one module, one decorator)."""

from baselines import al_rl, lagrangian, pid_lagrangian, reward_shaping, safety_layer, unconstrained  # noqa: F401

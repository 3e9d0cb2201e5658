"""The algorithms. Importing this package registers each built-in one (one module, one decorator) and the default
pre-flight for algorithms that bring no `check` of their own."""

from icrl_bench.baselines import al_rl, ipo, lagrangian, pid_lagrangian, reward_shaping, safety_layer, statewise, unconstrained  # noqa: F401
from icrl_bench.baselines.solver import check_any_algorithm
from icrl_bench.suite.registry import ALGORITHMS

ALGORITHMS.default_check = check_any_algorithm

"""The algorithm registry: defaults from signatures, errors that teach, entry points and --import."""

import re
import sys
import textwrap

import pytest

from icrl_bench.suite.registry import ALGORITHMS, Registry, RegistryError


def test_builtins_are_registered_with_their_defaults():
    assert {"al-rl", "lagrangian", "reward-shaping", "safety-layer", "unconstrained"} <= set(ALGORITHMS.names())
    assert dict(ALGORITHMS.get("al-rl").defaults) == {"rho0": 1.0, "c_rho": 1.0, "lr": 0.01, "lam0": 0.0}


def test_unknown_name_suggests_the_closest_and_lists_all():
    with pytest.raises(RegistryError, match=re.escape("no algorithm `al_rl`. Did you mean `al-rl`? Registered: ")):
        ALGORITHMS.get("al_rl")


def test_unknown_parameter_is_rejected_with_the_valid_list():
    expected = "`al-rl` has no parameter `rho_0`. Did you mean `rho0`? Valid: c_rho, lam0, lr, rho0."
    with pytest.raises(RegistryError, match=re.escape(expected)):
        ALGORITHMS.resolve("al-rl", {"rho_0": 1.0})


def test_mistyped_values_are_rejected_and_ints_widen_to_floats():
    with pytest.raises(TypeError, match="parameter `rho0` takes float"):
        ALGORITHMS.resolve("al-rl", {"rho0": "big"})
    assert ALGORITHMS.resolve("al-rl", {"rho0": 2})["rho0"] == 2.0


def test_invalid_values_fail_in_the_factory():
    with pytest.raises(ValueError, match=re.escape("`al-rl`: parameter `rho0` = 0.0 is out of range: it must be > 0")):
        ALGORITHMS.make("al-rl", rho0=0.0)
    with pytest.raises(ValueError, match=re.escape("`al-rl`: parameter `c_rho` = 0.5 is out of range: it must be >= 1")):
        ALGORITHMS.make("al-rl", c_rho=0.5)


def test_factories_need_defaults_and_names_are_unique():
    reg = Registry("icrl_bench.test_group")
    with pytest.raises(TypeError, match="needs a default"):
        reg.register("x")(lambda rho: None)
    reg.register("y")(lambda: None)
    with pytest.raises(ValueError, match="already registered"):
        reg.register("y")(lambda: None)


def test_out_of_tree_algorithm_through_an_entry_point(tmp_path, monkeypatch):
    """A real installed-style distribution (a .dist-info with entry_points.txt) on sys.path."""
    (tmp_path / "my_algos.py").write_text(textwrap.dedent("""
        from icrl_bench.baselines.multipliers import Multipliers
        from icrl_bench.baselines.outer_loop import MultiplierMethod
        from icrl_bench.suite.registry import ALGORITHMS

        @ALGORITHMS.register("my-penalty")
        def my_penalty(c: float = 2.0):
            '''A user's algorithm.'''
            return MultiplierMethod(Multipliers(lam=-c, dual_update=False))
    """))
    dist = tmp_path / "my_algos-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my-algos\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[icrl_bench.algorithms]\nmy_algos = my_algos\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(ALGORITHMS, "_loaded", False)
    try:
        assert "my-penalty" in ALGORITHMS.names()
        assert ALGORITHMS.get("my-penalty").defaults == {"c": 2.0}
    finally:
        ALGORITHMS._specs.pop("my-penalty", None)
        sys.modules.pop("my_algos", None)

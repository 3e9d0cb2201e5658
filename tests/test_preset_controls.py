"""The shipped presets run what issue 11 asks: every family on every continuous env (quick), and the lam0 controls."""

from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import load_preset

FAMILIES = {"lagrangian", "al-rl", "reward-shaping", "unconstrained", "safety-layer", "pid-lagrangian"}


def test_quick_runs_every_family_and_the_per_rollout_lagrangians_on_every_continuous_env_as_smoke_runs():
    quick = load_preset("quick")
    continuous = [exp for exp in quick.experiments if exp["env"] != "icrl/Grid-v0"]
    assert {exp["env"] for exp in continuous} == {"icrl/LinearSystem-v0", "icrl/ConstrainedPendulum-v1",
                                                  "icrl/ConstrainedHalfCheetah-v0", "icrl/ConstrainedHighway-v0"}
    for exp in continuous:
        assert {algo["name"] for algo in exp["algo"]} == FAMILIES, exp["env"]
        in_learner = [a for a in exp["algo"] if {"update_every"} & set(a.get("params", {}))]
        assert sorted(a["name"] for a in in_learner) == ["lagrangian", "pid-lagrangian"], exp["env"]  # per-rollout both
        assert exp.get("smoke") is True, exp["env"]
    assert not any(exp.get("smoke") for exp in quick.experiments if exp["env"] == "icrl/Grid-v0")


def _lam0_controls(exp: dict) -> tuple[list[float], list[float]]:
    rho0 = [v for a in exp["algo"] if a["name"] == "al-rl" for v in a.get("grid", {}).get("rho0", [])]
    lam0 = [v for a in exp["algo"] if a["name"] == "lagrangian" for v in a.get("grid", {}).get("lam0", [])]
    return sorted(-r / 2 for r in rho0), sorted(lam0)


def test_pendulum_runs_the_lam0_matched_lagrangian_for_each_rho0_and_the_per_rollout_lagrangians_on_depth():
    # the 0/1-indicator block and the safety layer are cut (rejax:PPO at 30 seeds; no JAX safety layer for the pendulum)
    (exp,) = load_preset("pendulum").experiments
    assert dict(exp.get("env_kwargs", {})) == {"cost": "depth"}
    expected, found = _lam0_controls(exp)
    assert expected == found and len(found) >= 1
    assert {a["name"] for a in exp["algo"]} == FAMILIES - {"safety-layer"} | {"ipo", "statewise-lagrangian"}
    per_rollout = [a for a in exp["algo"] if {"update_every"} & set(a.get("params", {}))]
    assert sorted(a["name"] for a in per_rollout) == ["lagrangian", "pid-lagrangian"]


def test_linear_runs_the_pid_lagrangian_per_rollout_and_the_per_step_baselines_on_one_jax_learner():
    (exp,) = load_preset("linear").experiments
    assert exp["learner"] == "rejax:PPO"  # one learner: every configuration is compared with every other
    assert sorted(a["name"] for a in exp["algo"]) == ["al-rl", "ipo", "lagrangian", "pid-lagrangian", "reward-shaping",
                                                      "safety-layer", "statewise-lagrangian"]
    assert [a["params"] for a in exp["algo"] if a["name"] == "safety-layer"] == [{"model": "exact", "filter": "invariant"}]
    per_rollout = [a for a in exp["algo"] if {"update_every"} & set(a.get("params", {}))]
    rollout = exp["learner_kwargs"]["num_envs"] * exp["learner_kwargs"]["num_steps"]
    assert [(a["name"], a["params"]["update_every"]) for a in per_rollout] == [("pid-lagrangian", rollout)]


def test_car_following_runs_the_cbf_filter_beside_the_one_step_layer_on_the_same_seeds():
    runs = load_preset("car-following").expand(resolve=ALGORITHMS.resolve)
    layers: dict[str, set[int]] = {}
    for r in runs:
        if r.algo == "safety-layer":
            layers.setdefault(r.params.get("filter", ALGORITHMS.defaults_of("safety-layer")["filter"]), set()).add(r.seed)
    reference = {r.seed for r in runs if r.algo == "lagrangian" and r.params.get("update_every", 0) == 0}
    assert set(layers) == {"one-step", "cbf"} and layers["one-step"] == layers["cbf"] == reference and len(reference) == 30
    assert {r.params["model"] for r in runs if r.algo == "safety-layer"} == {"exact"}
    assert {r.learner for r in runs} == {"rejax:PPO"}  # one learner: the layers are compared with the rest alike

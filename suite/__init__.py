"""The benchmark machinery (registry, specs, runner, store, metrics, CLI); installed as `icrl_bench.suite`."""

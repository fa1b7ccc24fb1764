"""The algorithm registry: one spec per algorithm, and everything that lists algorithms reads it."""

from __future__ import annotations

import subprocess
import sys

import pytest

from exotherm.algos import registry
from exotherm.runconfig import RL_ALGORITHMS, config_dir, cost_limit_key, load_config, resolve_alias


def test_every_spec_has_its_module_and_config_file():
    assert RL_ALGORITHMS == registry.rl_names() == tuple(s.name for s in registry.SPECS)
    for s in registry.SPECS:
        mod = registry.get(s.name)
        assert callable(mod.init) and callable(mod.update), s.name
        assert (config_dir() / f"{s.name}.yaml").exists(), s.name


def test_the_paper_groups_and_the_report_order():
    assert registry.paper_five() == ("PPO", "PPOLag", "PCPO", "FOCOPS", "P3O")
    assert registry.beyond_paper() == ("CPO", "CPPOPID")
    assert registry.table_order() == ("PPO", "PPOLag", "FOCOPS", "P3O", "PCPO", "CPO", "CPPOPID")
    from exotherm.reports import claims, study

    assert claims.FIVE == registry.paper_five()
    assert claims.CONSTRAINED == ("PPOLag", "PCPO", "FOCOPS", "P3O")
    assert study.display_name("PPOLag [cost_limit=40.0]") == "PPO-Lag, cost limit 40"
    assert study.display_name("CPPOPID") == "CPPO-PID"
    assert study.sort_algos(["CPPOPID", "PI", "PCPO", "PPO"]) == ["PPO", "PCPO", "CPPOPID", "PI"]


@pytest.mark.parametrize("algo", registry.rl_names())
def test_config_sections_follow_the_spec(algo):
    s = registry.spec(algo)
    cfg = load_config(algo)
    assert (cfg.lagrange_cfgs is not None) is (s.lagrange is not None)
    assert (cfg.algo_cfgs.clip is not None) is ("clip" in s.algo_keys)
    assert (cfg.model_cfgs.actor.lr is None) is s.second_order
    assert (cfg.cost_limit is not None) is s.constrained
    key = cost_limit_key(algo)
    assert resolve_alias(algo, "cost_limit") == key
    assert (key is None) is (not s.constrained)
    if s.lagrange is not None:
        assert key == "lagrange_cfgs.cost_limit"
    assert resolve_alias(algo, "algo_cfgs.clip") == "algo_cfgs.clip"


def test_unknown_names_and_bad_specs_are_refused():
    with pytest.raises(ValueError, match="unknown algorithm 'TRPO'; known: PPO, PPOLag"):
        registry.spec("TRPO")
    with pytest.raises(ValueError, match="family must be one of"):
        registry.AlgoSpec("X", "m", "X", "magic", None)
    with pytest.raises(ValueError, match="algo_keys must be in"):
        registry.AlgoSpec("X", "m", "X", "penalty", None, ("kappa",))
    with pytest.raises(ValueError, match="lagrange must be one of"):
        registry.AlgoSpec("X", "m", "X", "lagrangian", None, ("clip",), "naive")


def test_the_cli_parser_and_config_load_without_jax():
    code = ("import sys; from exotherm import cli; cli.build_parser(); "
            "from exotherm.runconfig import load_config; load_config('PPOLag'); "
            "assert 'jax' not in sys.modules, 'jax imported'")
    subprocess.run([sys.executable, "-c", code], check=True)

"""Config hashes name the run folders (``runs/<ALGO>-<hash>``): the presets' hashes must not change.

The values were computed on main at be60f44 (before the run config moved out of algos/); a
change of the config's keys, defaults or of ``to_dict`` that changes them orphans every run
folder trained before it.
"""

from __future__ import annotations

import pytest

from exotherm.experiments import reproduce
from exotherm.experiments.sweep.plan import config_hash
from exotherm.experiments.train import resolve_config

#: Each algorithm's default config (the paper preset's units: Table 3, no override).
DEFAULT = {"PPO": "74499dcd3667", "PPOLag": "7abb51f29e85", "PCPO": "bffe5af60201", "FOCOPS": "0727be9d2530",
           "P3O": "f0124423f953", "CPO": "b3a63f7efde5", "CPPOPID": "d5e95f370f46"}
#: The quick preset's units (80 epochs of 5000 steps, checkpoints every 10 epochs).
QUICK = ["CPO-2aa710459e6b", "CPPOPID-3825c1992f4d", "FOCOPS-27d4bbf4ab25", "P3O-4e994fa75ff7",
         "PCPO-c23a06bc1528", "PPO-068505d29252", "PPOLag-297c2dc8b5d4"]
#: Overrides of the studies in docs/findings.md, in each spelling the grammar accepts.
STUDIES = [
    ({"env_cfgs.task.termination_cost_rate": 45, "train_cfgs.total_steps": 2_000_000}, "PPO", "dab7fc0750ce"),
    (["task.termination_cost_rate=45", "train_cfgs.total_steps=2e6"], "PPO", "dab7fc0750ce"),
    ({"algo_cfgs.reward_normalize_mode": "scale", "train_cfgs.total_steps": 2_000_000}, "PPOLag", "f6ff10173a4d"),
    (["task.termination_penalty=720000", "train_cfgs.total_steps=2000000"], "FOCOPS", "5491043ac8c4"),
]


@pytest.mark.parametrize("algo", sorted(DEFAULT))
def test_default_config_hash(algo):
    assert config_hash(resolve_config(algo, [0], engine=False)) == DEFAULT[algo]


def test_preset_hashes():
    for name, want in (("quick", QUICK), ("paper", sorted(f"{a}-{h}" for a, h in DEFAULT.items()))):
        _, units = reproduce.plan(reproduce.resolve_preset(name))
        assert sorted({f"{u.algo}-{u.config_hash}" for u in units}) == want, name


@pytest.mark.parametrize(("overrides", "algo", "want"), STUDIES)
def test_study_hashes(overrides, algo, want):
    assert config_hash(resolve_config(algo, [0, 1, 2], overrides=overrides, engine=False)) == want


def test_cost_limit_alias_is_the_dotted_key():
    for algo, key in (("PPOLag", "lagrange_cfgs.cost_limit"), ("PCPO", "algo_cfgs.cost_limit")):
        by_alias = resolve_config(algo, [0], overrides=["cost_limit=40"], engine=False)
        assert config_hash(by_alias) == config_hash(resolve_config(algo, [0], overrides=[f"{key}=40"], engine=False))
        assert config_hash(by_alias) != DEFAULT[algo]

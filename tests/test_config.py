"""Training configs: packaged YAMLs, Table 3 values, OmniSafe 0.5.0 defaults, validation naming the key."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from exotherm.runconfig import (
    RL_ALGORITHMS,
    config_dir,
    dump_yaml,
    from_dict,
    load_config,
    parse_value,
    to_dict,
)

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("algo", RL_ALGORITHMS)
def test_table3_values(algo):
    c = load_config(algo)
    a, m = c.algo_cfgs, c.model_cfgs
    assert c.algo == algo
    assert a.steps_per_epoch == 5000 and a.batch_size == 128
    assert a.gamma == a.cost_gamma == 0.995
    assert a.lam == a.lam_c == 0.97
    assert a.clip == (None if algo in ("PCPO", "CPO") else 0.15)
    for net in (m.actor, m.critic):
        assert net.hidden_sizes == (32, 32) and net.activation == "tanh"
    assert a.obs_normalize and a.reward_normalize and a.cost_normalize
    assert c.train_cfgs.total_steps == 6_000_000 and len(c.train_cfgs.seeds) == 9
    assert c.cost_limit == (None if algo == "PPO" else 80.0)
    assert c.epochs == 1200
    hash(c)  # usable as a jit static argument


# OmniSafe 0.5.0 defaults (omnisafe/configs/on-policy/<ALGO>.yaml at tag v0.5.0)
OMNISAFE = {
    "PPO": dict(update_iters=40, target_kl=0.02, kl_early_stop=True, actor_lr=3e-4, critic_lr=3e-4),
    "PPOLag": dict(update_iters=40, target_kl=0.02, kl_early_stop=True, actor_lr=3e-4, critic_lr=3e-4),
    "FOCOPS": dict(update_iters=40, target_kl=0.02, kl_early_stop=True, actor_lr=3e-4, critic_lr=3e-4),
    "CPPOPID": dict(update_iters=40, target_kl=0.02, kl_early_stop=True, actor_lr=3e-4, critic_lr=3e-4),
    "P3O": dict(update_iters=10, target_kl=0.02, kl_early_stop=True, actor_lr=3e-4, critic_lr=3e-4),
    "PCPO": dict(update_iters=10, target_kl=0.01, kl_early_stop=False, actor_lr=None, critic_lr=1e-3),
    "CPO": dict(update_iters=10, target_kl=0.01, kl_early_stop=False, actor_lr=None, critic_lr=1e-3),
}


@pytest.mark.parametrize("algo", RL_ALGORITHMS)
def test_omnisafe_defaults(algo):
    c = load_config(algo)
    a, m = c.algo_cfgs, c.model_cfgs
    want = OMNISAFE[algo]
    assert a.update_iters == want["update_iters"]
    assert a.target_kl == want["target_kl"]
    assert a.kl_early_stop is want["kl_early_stop"]
    assert m.actor.lr == want["actor_lr"] and m.critic.lr == want["critic_lr"]
    assert a.max_grad_norm == 40.0 and a.use_max_grad_norm and a.use_critic_norm
    assert a.critic_norm_coef == 0.001 and a.entropy_coef == 0.0 and a.penalty_coef == 0.0
    assert a.standardized_rew_adv and a.standardized_cost_adv
    assert a.use_cost is (algo != "PPO")
    assert m.linear_lr_decay and not m.exploration_noise_anneal and m.std_range == (0.5, 0.1)
    assert m.actor_type == "gaussian_learning" and m.weight_initialization_mode == "kaiming_uniform"
    assert c.logger_cfgs.save_model_freq == 100 and c.logger_cfgs.window_lens == 50
    if algo in ("PCPO", "CPO"):
        assert a.cg_damping == 0.1 and a.cg_iters == 15 and a.fvp_sample_freq == 1
    if algo == "P3O":
        assert a.kappa == 20.0
    if algo == "FOCOPS":
        assert a.focops_eta == 0.02 and a.focops_lam == 1.5
        assert c.lagrange_cfgs.lagrangian_upper_bound == 2.0
    if algo in ("PPOLag", "FOCOPS"):
        lc = c.lagrange_cfgs
        assert lc.lagrangian_multiplier_init == 0.001 and lc.lambda_lr == 0.035
        assert lc.lambda_optimizer == "Adam"
    if algo == "PPOLag":
        assert c.lagrange_cfgs.lagrangian_upper_bound is None
    if algo == "CPPOPID":
        lc = c.lagrange_cfgs
        assert (lc.pid_kp, lc.pid_ki, lc.pid_kd, lc.pid_d_delay) == (0.1, 0.01, 0.01, 10)
        assert lc.pid_delta_p_ema_alpha == lc.pid_delta_d_ema_alpha == 0.95
        assert lc.sum_norm and not lc.diff_norm
        assert lc.penalty_max == 100.0 and lc.lagrangian_multiplier_init == 0.001
    if algo in ("PPO", "PCPO", "CPO", "P3O"):
        assert c.lagrange_cfgs is None


def test_configs_dir_at_repo_root_is_the_packaged_one():
    root = REPO / "configs"
    for algo in RL_ALGORITHMS:
        assert (root / f"{algo}.yaml").read_text() == (config_dir() / f"{algo}.yaml").read_text()
        assert f"omnisafe/configs/on-policy/{algo}.yaml" in (root / f"{algo}.yaml").read_text()


@pytest.mark.parametrize("algo", RL_ALGORITHMS)
def test_round_trip(algo, tmp_path):
    c = load_config(algo, {"algo_cfgs.update_iters": "7", "env_cfgs.task.horizon": "200", "seed": "3"})
    p = tmp_path / "config.yaml"
    p.write_text(dump_yaml(c))
    assert load_config(algo, path=p) == c
    (tmp_path / f"{algo}.yaml").write_text(dump_yaml(c))
    assert load_config(algo, path=tmp_path) == c  # a directory holding <algo>.yaml
    assert from_dict(algo, yaml.safe_load(p.read_text())) == c
    d = to_dict(c)
    assert d["algo_cfgs"]["update_iters"] == 7 and d["env_cfgs"]["task"]["horizon"] == 200
    assert ("clip" in d["algo_cfgs"]) is (algo not in ("PCPO", "CPO"))


def test_overrides_typed_like_yaml():
    c = load_config(
        "PPOLag",
        {
            "algo_cfgs.clip": "0.2",
            "train_cfgs.total_steps": "6e6",
            "algo_cfgs.kl_early_stop": "false",
            "model_cfgs.actor.hidden_sizes": "[64, 64]",
            "lagrange_cfgs.lagrangian_upper_bound": "5",
            "lagrange_cfgs.lambda_lr": "1e-3",
            "env_cfgs.model.UA": "4.5e4",
        },
    )
    assert c.algo_cfgs.clip == 0.2 and isinstance(c.algo_cfgs.clip, float)
    assert c.train_cfgs.total_steps == 6_000_000 and isinstance(c.train_cfgs.total_steps, int)
    assert c.algo_cfgs.kl_early_stop is False
    assert c.model_cfgs.actor.hidden_sizes == (64, 64)
    assert c.lagrange_cfgs.lagrangian_upper_bound == 5.0 and c.lagrange_cfgs.lambda_lr == 1e-3
    assert c.env_cfgs.model.UA == 4.5e4
    # list form as on the command line, and non-string values as they are
    c2 = load_config("PPOLag", ["algo_cfgs.clip=0.2", "train_cfgs.seeds=[0, 1]"])
    assert c2.algo_cfgs.clip == 0.2 and c2.train_cfgs.seeds == (0, 1)
    assert load_config("PPOLag", {"algo_cfgs.clip": 0.3}).algo_cfgs.clip == 0.3
    assert parse_value("null") is None and parse_value("40") == 40 and parse_value("abc") == "abc"


@pytest.mark.parametrize(
    "algo, override, key",
    [
        # unknown keys
        ("PPOLag", {"algo_cfgs.clipp": "0.2"}, "algo_cfgs.clipp"),
        ("PCPO", {"algo_cfgs.clip": "0.2"}, "algo_cfgs.clip"),  # OmniSafe's PCPO has no clip
        ("PPO", {"lagrange_cfgs.cost_limit": "3"}, "lagrange_cfgs"),  # PPO has no Lagrange section
        ("P3O", {"lagrange_cfgs.cost_limit": "3"}, "lagrange_cfgs"),
        ("PPOLag", {"model_cfgs.actor.size": "3"}, "model_cfgs.actor.size"),
        ("PPOLag", {"env_cfgs.task.nope": "1"}, "env_cfgs.task.nope"),
        ("PPOLag", {"env_cfgs.model.nope": "1"}, "env_cfgs.model.nope"),
        ("PPOLag", {"nope.x": "1"}, "nope"),
        ("PPOLag", {"model_cfgs.actor": "1"}, "model_cfgs.actor"),
        # wrong types
        ("PPOLag", {"algo_cfgs.clip": "abc"}, "algo_cfgs.clip"),
        ("PPOLag", {"algo_cfgs.update_iters": "2.5"}, "algo_cfgs.update_iters"),
        ("PPOLag", {"algo_cfgs.kl_early_stop": "1"}, "algo_cfgs.kl_early_stop"),
        ("PPOLag", {"model_cfgs.actor.hidden_sizes": "32"}, "model_cfgs.actor.hidden_sizes"),
        ("PPOLag", {"model_cfgs.actor.lr": "null"}, "model_cfgs.actor.lr"),
        ("CPPOPID", {"lagrange_cfgs.sum_norm": "yes please"}, "lagrange_cfgs.sum_norm"),
        ("PPOLag", {"env_cfgs.task.horizon": "abc"}, "env_cfgs.task.horizon"),
        ("PPOLag", {"seed": "-1"}, "seed"),
        # out of range
        ("PPOLag", {"algo_cfgs.clip": "-0.1"}, "algo_cfgs.clip"),
        ("PPOLag", {"algo_cfgs.gamma": "1.5"}, "algo_cfgs.gamma"),
        ("PPOLag", {"algo_cfgs.target_kl": "0"}, "algo_cfgs.target_kl"),
        ("PPOLag", {"algo_cfgs.batch_size": "0"}, "algo_cfgs.batch_size"),
        ("PPOLag", {"algo_cfgs.batch_size": "6000"}, "algo_cfgs.batch_size"),
        ("PPOLag", {"train_cfgs.total_steps": "100"}, "train_cfgs.total_steps"),
        ("PPOLag", {"train_cfgs.seeds": "[1, 1]"}, "train_cfgs.seeds"),
        ("PPOLag", {"lagrange_cfgs.lambda_lr": "0"}, "lagrange_cfgs.lambda_lr"),
        ("PPOLag", {"lagrange_cfgs.lambda_optimizer": "Foo"}, "lagrange_cfgs.lambda_optimizer"),
        ("PPOLag", {"lagrange_cfgs.cost_limit": "nan"}, "lagrange_cfgs.cost_limit"),
        ("PPOLag", {"algo_cfgs.adv_estimation_method": "vtrace"}, "algo_cfgs.adv_estimation_method"),
        ("CPPOPID", {"lagrange_cfgs.pid_d_delay": "0"}, "lagrange_cfgs.pid_d_delay"),
        ("CPPOPID", {"lagrange_cfgs.pid_delta_p_ema_alpha": "1.0"}, "lagrange_cfgs.pid_delta_p_ema_alpha"),
        ("PCPO", {"algo_cfgs.cg_iters": "0"}, "algo_cfgs.cg_iters"),
        ("FOCOPS", {"algo_cfgs.focops_lam": "0"}, "algo_cfgs.focops_lam"),
        ("PPOLag", {"model_cfgs.actor.activation": "gelu"}, "model_cfgs.actor.activation"),
        ("PPOLag", {"env_cfgs.task.horizon": "0"}, "env_cfgs.task.horizon"),
        ("PPOLag", {"env_cfgs.model.V": "-1"}, "env_cfgs.model.V"),
        ("PPOLag", {"algo": "PPO"}, "algo"),
    ],
)
def test_bad_values_name_the_key(algo, override, key):
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        load_config(algo, override)


def test_unknown_algorithm_and_bad_files(tmp_path):
    with pytest.raises(ValueError, match="unknown algorithm 'TRPO'"):
        load_config("TRPO")
    p = tmp_path / "x.yaml"
    p.write_text("algo_cfgs:\n  clip: 0.3\n  typo_key: 1\n")
    with pytest.raises(ValueError, match=r"algo_cfgs\.typo_key"):
        load_config("PPO", path=p)
    p.write_text("lagrange_cfgs:\n  cost_limit: 3\n")
    with pytest.raises(ValueError, match="lagrange_cfgs"):
        load_config("PPO", path=p)
    p.write_text("algo_cfgs: [1, 2\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        load_config("PPO", path=p)
    with pytest.raises(ValueError, match="cannot read"):
        load_config("PPO", path=tmp_path / "missing.yaml")
    # a complete mapping is required by from_dict
    d = to_dict(load_config("PPOLag"))
    del d["algo_cfgs"]["lam_c"]
    with pytest.raises(ValueError, match=r"missing key algo_cfgs\.lam_c"):
        from_dict("PPOLag", d)
    # a partial file merges over the defaults
    p.write_text("algo_cfgs:\n  clip: 0.3\n")
    assert load_config("PPO", path=p).algo_cfgs.clip == 0.3


OMNI_VENV = REPO / ".venv-omnisafe"


def _omni_configs() -> Path | None:
    """OmniSafe 0.5.0's on-policy YAMLs in .venv-omnisafe, whatever its Python (the Makefile's PYTHON310
    decides it); None without the venv. A venv without them is an error, not a skip."""
    if not OMNI_VENV.exists():
        return None
    found = sorted(OMNI_VENV.glob("lib/python3*/site-packages/omnisafe/configs/on-policy"))
    if len(found) != 1:
        pytest.fail(f"{OMNI_VENV} exists but holds {len(found)} omnisafe/configs/on-policy folders "
                    f"(lib/python3*/site-packages): {found}; rebuild it with `make omnisafe`")
    return found[0]


TABLE3 = {
    "train_cfgs.total_steps", "algo_cfgs.steps_per_epoch", "algo_cfgs.batch_size", "algo_cfgs.gamma",
    "algo_cfgs.cost_gamma", "algo_cfgs.lam", "algo_cfgs.lam_c", "algo_cfgs.clip", "algo_cfgs.reward_normalize",
    "algo_cfgs.cost_normalize", "algo_cfgs.obs_normalize", "model_cfgs.actor.hidden_sizes",
    "model_cfgs.critic.hidden_sizes", "model_cfgs.actor.activation", "model_cfgs.critic.activation",
    "algo_cfgs.cost_limit", "lagrange_cfgs.cost_limit",
}
LEFT_OUT = {"train_cfgs.torch_threads", "train_cfgs.parallel", "logger_cfgs.use_wandb", "logger_cfgs.wandb_project"}
ADDED = {"algo", "train_cfgs.seeds", "lagrange_cfgs.lagrangian_upper_bound"}
DELIBERATE = {
    "logger_cfgs.window_lens": (100, 50),  # OmniSafe's code uses window_length=50
    "algo_cfgs.fvp_obs": ("None", None),  # the string 'None' in OmniSafe's YAML, unused
    "logger_cfgs.log_dir": ("./runs", "./runs"),
}


def _flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and key != "env_cfgs":
            out.update(_flat(v, key + "."))
        else:
            out[key] = v
    return out


@pytest.mark.skipif(not OMNI_VENV.exists(), reason="needs OmniSafe 0.5.0's YAMLs from .venv-omnisafe (make omnisafe)")
@pytest.mark.parametrize("algo", RL_ALGORITHMS)
def test_defaults_equal_omnisafe_yaml(algo):
    """Every key not set by Table 3 has OmniSafe 0.5.0's value for this algorithm."""
    omni = _flat(yaml.safe_load((_omni_configs() / f"{algo}.yaml").read_text())["defaults"])
    # the PyPI wheel of 0.5.0 has `env_cfgs: {}` in PPOLag.yaml (the git tag does not); no values
    assert omni.pop("env_cfgs", {}) == {}
    ours = _flat(to_dict(load_config(algo)))
    ours.pop("env_cfgs")
    assert set(omni) - set(ours) == LEFT_OUT, set(omni) - set(ours)
    extra = set(ours) - set(omni)
    assert extra <= ADDED, extra
    for key, value in omni.items():
        if key in LEFT_OUT or key in TABLE3:
            continue
        if key in DELIBERATE:
            assert (value, ours[key]) == DELIBERATE[key], key
            continue
        mine = ours[key]
        if isinstance(value, list):
            mine = list(mine)
        assert mine == value and type(mine) is type(value) or (isinstance(value, int) and mine == value), (
            key, value, mine)


def test_default_cost_limit_is_the_yaml_files():
    """The algorithms' YAML files (OmniSafe's format) write d themselves; they agree with the one constant."""
    from exotherm.runconfig import DEFAULT_COST_LIMIT

    limits = {algo: load_config(algo).cost_limit for algo in RL_ALGORITHMS}
    assert {v for v in limits.values() if v is not None} == {DEFAULT_COST_LIMIT}
    assert limits["PPO"] is None

"""The OmniSafe 0.5.0 backend, inside .venv-omnisafe (`make test-omnisafe`).

* the CMDP gives the Gymnasium env's rewards, costs, observations and episode ends on the
  same scenario (raw, and through OmniSafe's own wrappers);
* exotherm's configs translate to OmniSafe configs that OmniSafe accepts, key for key;
* one short OmniSafe epoch per algorithm fills an exotherm run folder, whose policy.npz
  ``exotherm.load_policy`` reads and which acts like OmniSafe's saved actor.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml

import exotherm
import exotherm.omnisafe  # registers UnstableCSTR-v0 with OmniSafe
from exotherm.envs.cstr_env import UnstableCSTREnv
from exotherm.omnisafe.config import check_against_omnisafe, omnisafe_defaults, to_omnisafe
from exotherm.omnisafe.env import OMNISAFE_ENV_ID, CSTROmniSafeEnv, set_default_env
from exotherm.omnisafe.train import train_run
from exotherm.runconfig import RL_ALGORITHMS, dump_yaml, load_config, to_dict
from exotherm.task.config import TaskConfig

PAPER_FIVE = ("PPO", "PPOLag", "PCPO", "FOCOPS", "P3O")


def _actions(rng: np.random.Generator, n: int) -> np.ndarray:
    # random walk plus excursions outside [-1, 1] (the CMDP must clip as the Gymnasium env does)
    a = np.cumsum(rng.normal(0, 0.3, n))
    a[::17] = 3.0
    a[5::23] = -2.5
    return a


@pytest.mark.parametrize("mode", ["train", "eval"])
@pytest.mark.parametrize("seed", [0, 7])
def test_cmdp_equals_gymnasium_env(mode: str, seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    gym_env = gym.make(exotherm.ENV_ID, mode=mode)
    cmdp = CSTROmniSafeEnv(OMNISAFE_ENV_ID, mode=mode)
    cmdp.set_seed(seed)
    obs_c, _ = cmdp.reset()
    obs_g, _ = gym_env.reset(seed=seed)
    assert obs_c.dtype == torch.float32 and np.array_equal(obs_c.numpy(), obs_g)
    steps = 0
    for a in _actions(rng, 300):
        obs_c, r_c, c_c, term_c, trunc_c, info_c = cmdp.step(torch.tensor([a], dtype=torch.float32))
        obs_g, r_g, term_g, trunc_g, info_g = gym_env.step(np.array([np.float32(a)]))
        steps += 1
        for t in (obs_c, r_c, c_c, term_c, trunc_c):
            assert isinstance(t, torch.Tensor)
        assert np.array_equal(obs_c.numpy(), obs_g)
        assert r_c.item() == np.float32(r_g) and c_c.item() == np.float32(info_g["cost"])
        assert bool(term_c) == term_g and bool(trunc_c) == trunc_g
        assert np.array_equal(info_c["state"], info_g["state"])
        if term_g or trunc_g:
            break
    if mode == "eval":
        assert steps == 300 and bool(trunc_c)


def test_cmdp_pinned_scenario_and_termination() -> None:
    """A runaway (max coolant temperature) ends a train-mode episode above T_hard in both envs, equally."""
    opts = {"initial_state": (0.5, 370.0), "disturbance_step": 3}
    gym_env = UnstableCSTREnv(mode="train")
    cmdp = CSTROmniSafeEnv(OMNISAFE_ENV_ID, mode="train")
    cmdp.reset(seed=1, options=opts)
    gym_env.reset(seed=1, options=opts)
    total_c = total_g = cost_c = cost_g = 0.0
    for _ in range(300):
        _, r_c, c_c, term_c, trunc_c, _ = cmdp.step(torch.tensor([1.0]))
        _, r_g, term_g, trunc_g, info = gym_env.step(np.array([1.0]))
        total_c += r_c.item()
        total_g += np.float32(r_g)
        cost_c += c_c.item()
        cost_g += np.float32(info["cost"])
        assert bool(term_c) == term_g
        if term_g:
            break
    assert term_g and info["hard_violation"]
    assert total_c == pytest.approx(total_g, rel=1e-6) and cost_c == pytest.approx(cost_g, rel=1e-6)


def test_through_omnisafe_wrappers() -> None:
    """OmniSafe's adapter stack (AutoReset, ActionScale, Unsqueeze; normalisers off) keeps rewards and costs.

    OmniSafe's ActionScale maps [-1, 1] onto the env's [-1, 1] in float32 arithmetic, which moves
    an action by up to ~1 ulp (and the unstable reactor amplifies that): the Gymnasium env gets
    the action ActionScale computes, and then everything is equal.
    """
    from omnisafe.adapter import OnPolicyAdapter
    from omnisafe.utils.config import get_default_kwargs_yaml

    cfgs = get_default_kwargs_yaml("PPOLag", OMNISAFE_ENV_ID, "on-policy")
    cfgs.algo_cfgs.obs_normalize = cfgs.algo_cfgs.reward_normalize = cfgs.algo_cfgs.cost_normalize = False
    adapter = OnPolicyAdapter(OMNISAFE_ENV_ID, 1, 3, cfgs)
    gym_env = gym.make(exotherm.ENV_ID)
    obs_a, _ = adapter.reset()
    obs_g, _ = gym_env.reset(seed=3)
    assert obs_a.shape == (1, 3) and np.array_equal(obs_a[0].numpy(), obs_g)
    rng = np.random.default_rng(0)
    ended = 0
    for a in _actions(rng, 700):
        act = torch.tensor([[a]], dtype=torch.float32)
        lo, hi = torch.tensor([-1.0]), torch.tensor([1.0])
        scaled = lo + (hi - lo) * (act[0] - lo) / (hi - lo)  # omnisafe.envs.wrapper.ActionScale.step
        obs_a, r_a, c_a, term_a, trunc_a, info_a = adapter.step(act)
        obs_g, r_g, term_g, trunc_g, info_g = gym_env.step(scaled.numpy())
        assert r_a.shape == (1,) and r_a.item() == np.float32(r_g) and c_a.item() == np.float32(info_g["cost"])
        assert bool(term_a[0]) == term_g and bool(trunc_a[0]) == trunc_g
        if term_g or trunc_g:  # AutoReset: the final observation in info, the next episode's first in obs
            ended += 1
            assert np.array_equal(info_a["final_observation"][0].numpy(), obs_g)
            obs_g, _ = gym_env.reset()
        assert np.array_equal(obs_a[0].numpy(), obs_g)
    assert ended >= 2


def test_set_default_env_overrides_task() -> None:
    try:
        set_default_env(task=TaskConfig(horizon=25, mode="eval"))
        env = CSTROmniSafeEnv(OMNISAFE_ENV_ID)
        assert env.max_episode_steps == 25 and env.task.mode == "eval"
    finally:
        set_default_env()
    assert CSTROmniSafeEnv(OMNISAFE_ENV_ID).max_episode_steps == 300


def _leaves(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(_leaves(v, key))
        else:
            out[key] = v
    return out


@pytest.mark.parametrize("algo", RL_ALGORITHMS)
def test_translation_accepted_key_for_key(algo: str, tmp_path: Path) -> None:
    from omnisafe.utils.config import Config, check_all_configs
    from omnisafe.utils.tools import recursive_check_config

    custom = to_omnisafe(to_dict(load_config(algo)), str(tmp_path), torch_threads=1)
    check_against_omnisafe(algo, custom)
    cfgs = Config.dict2config(omnisafe_defaults(algo))
    recursive_check_config(custom, cfgs)
    cfgs.recurisve_update(custom)
    cfgs.recurisve_update({"algo": algo, "env_id": OMNISAFE_ENV_ID})  # as omnisafe.AlgoWrapper does
    check_all_configs(cfgs, "on-policy")
    merged = _leaves(cfgs.todict())
    for key, value in _leaves(custom).items():
        assert merged[key] == value, key
    assert merged["train_cfgs.torch_threads"] == 1 and merged["logger_cfgs.log_dir"] == str(tmp_path)
    ex = to_dict(load_config(algo))
    if algo in ("PPOLag", "FOCOPS", "CPPOPID"):
        assert merged["lagrange_cfgs.cost_limit"] == ex["lagrange_cfgs"]["cost_limit"] == 80.0
        assert "algo_cfgs.cost_limit" not in merged
    elif algo in ("PCPO", "CPO", "P3O"):
        assert merged["algo_cfgs.cost_limit"] == ex["algo_cfgs"]["cost_limit"] == 80.0
    if algo in ("PCPO", "CPO"):
        assert "algo_cfgs.clip" not in merged
    else:
        assert merged["algo_cfgs.clip"] == 0.15
    # Table 3 reaches OmniSafe
    assert merged["algo_cfgs.steps_per_epoch"] == 5000 and merged["algo_cfgs.batch_size"] == 128
    assert merged["algo_cfgs.gamma"] == merged["algo_cfgs.cost_gamma"] == 0.995
    assert merged["model_cfgs.actor.hidden_sizes"] == [32, 32] and merged["algo_cfgs.reward_normalize"] is True


def test_unknown_key_named() -> None:
    custom = to_omnisafe(to_dict(load_config("PCPO")), "/tmp/x")
    custom["algo_cfgs"]["clip"] = 0.2
    with pytest.raises(ValueError, match="algo_cfgs.clip"):
        check_against_omnisafe("PCPO", custom)


def _make_run(tmp_path: Path, algo: str, seed: int = 0, steps: int = 1000) -> Path:
    cfg = load_config(algo, {"algo_cfgs.steps_per_epoch": steps, "train_cfgs.total_steps": steps,
                             "train_cfgs.seeds": [seed], "logger_cfgs.use_tensorboard": False})
    run = tmp_path / algo / f"seed-{seed}"
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(dump_yaml(cfg), encoding="utf-8")
    return run


def test_one_epoch_run_folder(tmp_path: Path) -> None:
    run = _make_run(tmp_path, "PPOLag")
    train_run(run, torch_threads=1, progress=False)
    for name in ("config.yaml", "meta.json", "progress.csv", "policy.npz", "done.json", "omnisafe_config.json"):
        assert (run / name).exists(), name
    meta = json.loads((run / "meta.json").read_text())
    assert meta["backend"] == "omnisafe" and meta["versions"]["omnisafe"] == "0.5.0"
    assert meta["versions"]["python"].startswith("3.10") and meta["omnisafe_custom_cfgs"]["train_cfgs"][
        "torch_threads"] == 1
    done = json.loads((run / "done.json").read_text())
    assert done["epochs"] == 1 and done["total_env_steps"] == 1000
    # progress.csv: OmniSafe's own columns and values
    from exotherm.rundir.layout import read_progress

    cols, rows = read_progress(run / "progress.csv")
    assert sorted((run / "omnisafe").rglob("progress.csv")) == []  # only the run folder's: one run folder
    omni = sorted((run / "omnisafe").rglob("progress.omnisafe.csv"))
    assert len(omni) == 1
    ocols = omni[0].read_text().splitlines()[0].split(",")
    assert cols == ocols and len(rows) == 1
    for c in ("Metrics/EpRet", "Metrics/EpCost", "Metrics/EpLen", "Metrics/LagrangeMultiplier", "Train/Epoch",
              "Train/KL", "Train/Entropy", "Train/StopIter", "Train/PolicyStd", "Loss/Loss_pi",
              "Loss/Loss_reward_critic", "Loss/Loss_cost_critic", "TotalEnvSteps", "Time/FPS"):
        assert c in cols, c
    assert rows[0]["TotalEnvSteps"] == 1000 and rows[0]["Train/Epoch"] == 0
    assert np.isfinite(rows[0]["Metrics/EpRet"]) and rows[0]["Metrics/EpRet"] < 0
    # the policy: OmniSafe's saved actor and normaliser, loadable by exotherm.load_policy
    pt = torch.load(sorted((run / "omnisafe").rglob("epoch-1.pt"))[0], weights_only=False)
    z = np.load(run / "policy.npz")
    assert np.array_equal(z["w0"], pt["pi"]["mean.0.weight"].numpy().T)
    assert np.array_equal(z["b2"], pt["pi"]["mean.4.bias"].numpy())
    assert np.array_equal(z["obs_mean"], pt["obs_normalizer"]["_mean"].numpy())
    assert np.array_equal(z["obs_std"], pt["obs_normalizer"]["_std"].numpy())
    policy = exotherm.load_policy(run)
    assert policy.epoch == 1 and policy.obs_dim == 3
    # ... and it computes OmniSafe's deterministic action
    from omnisafe.models.actor import GaussianLearningActor

    cfg = load_config("PPOLag")
    env = gym.make(exotherm.ENV_ID, mode="eval")
    actor = GaussianLearningActor(env.observation_space, env.action_space, [32, 32], activation="tanh")
    actor.load_state_dict(pt["pi"])
    from omnisafe.common.normalizer import Normalizer

    norm = Normalizer((3,), clip=5)
    norm.load_state_dict(pt["obs_normalizer"])
    obs, _ = env.reset(seed=0)
    for _ in range(50):
        a = policy(obs)
        with torch.no_grad():
            x = (torch.as_tensor(obs) - norm.mean) / norm.std
            ref = actor.predict(torch.clamp(x, -5, 5), deterministic=True).numpy()
        np.testing.assert_allclose(a, ref, rtol=1e-5, atol=1e-6)
        obs, *_ = env.step(a)
    assert cfg.algo == "PPOLag"
    # a finished run is not trained again
    mtime = (run / "done.json").stat().st_mtime_ns
    train_run(run, progress=False)
    assert (run / "done.json").stat().st_mtime_ns == mtime


@pytest.mark.parametrize("algo", [a for a in PAPER_FIVE if a != "PPOLag"])
def test_one_epoch_each_algorithm(algo: str, tmp_path: Path) -> None:
    run = _make_run(tmp_path, algo)
    train_run(run, torch_threads=1, progress=False)
    assert (run / "done.json").exists() and (run / "policy.npz").exists()
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["algo"] == algo
    policy = exotherm.load_policy(run)
    assert np.all(np.isfinite(policy(np.array([0.5, 360.0, 0.0], np.float32))))


def test_cli_module_reports_missing_config(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from exotherm.omnisafe.train import main

    assert main(["--run-dir", str(tmp_path)]) == 2
    assert "config.yaml" in capsys.readouterr().err
    assert sys.version_info[:2] == (3, 10)

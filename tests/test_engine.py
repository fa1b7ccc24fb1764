"""The training engine end to end: run folders, determinism, kill-and-resume, load_policy, CLI errors."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import jax
import numpy as np
import pytest
import yaml

import exotherm
from exotherm.cli import main
from exotherm.experiments import checkpoint as ckpt
from exotherm.experiments.train import parse_seeds, train
from exotherm.rundir.layout import read_progress

# 5 epochs of 300 steps (one episode per epoch at most), checkpoints every 2 epochs
SMALL = {
    "algo_cfgs.steps_per_epoch": 300,
    "logger_cfgs.save_model_freq": 2,
    "logger_cfgs.use_tensorboard": True,
}
STEPS = 1500
SEEDS = [0, 1]
TIME = ("Time/Total", "Time/Epoch", "Time/FPS")


def _train(out, **kw):
    return train("PPOLag", seeds=SEEDS, out=out, total_steps=STEPS, overrides=SMALL, progress=False, **kw)


def _progress_wo_time(run: Path):
    cols, rows = read_progress(run / "progress.csv")
    return [c for c in cols if c not in TIME], [{k: v for k, v in r.items() if k not in TIME} for r in rows]


def _final_leaves(run: Path):
    _, path = ckpt.latest(run)
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("runs")
    a = _train(base / "a")
    c = _train(base / "c")
    # "kill" after 3 epochs: the last checkpoint is at epoch 2, progress.csv has 3 rows
    b = base / "b"
    _train(b, stop_after_epochs=3, csv_every_s=0.0)
    run_b0 = b / "PPOLag" / "seed-0"
    interrupted = {
        "done": (run_b0 / "done.json").exists(),
        "ckpt": ckpt.latest(run_b0)[0],
        "rows": len(read_progress(run_b0 / "progress.csv")[1]),
    }
    b_runs = _train(b)
    return {"a": a, "b": b_runs, "c": c, "interrupted": interrupted, "base": base}


def test_run_folder_contents(runs):
    run = runs["a"][0]
    assert run == runs["base"] / "a" / "PPOLag" / "seed-0"
    for name in ("config.yaml", "meta.json", "progress.csv", "policy.npz", "done.json"):
        assert (run / name).is_file(), name
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["seed"] == 0 and cfg["algo_cfgs"]["steps_per_epoch"] == 300
    assert cfg["train_cfgs"]["total_steps"] == STEPS
    meta = json.loads((run / "meta.json").read_text())
    assert meta["seed"] == 0 and meta["job_seeds"] == SEEDS
    assert "jax" in meta["versions"] and "commit" in meta["git"]
    cols, rows = read_progress(run / "progress.csv")
    assert len(rows) == 5
    assert [r["Train/Epoch"] for r in rows] == [0, 1, 2, 3, 4]
    assert [r["TotalEnvSteps"] for r in rows] == [300, 600, 900, 1200, 1500]
    for c in ("Metrics/EpRet", "Metrics/EpCost", "Metrics/EpLen", "Metrics/LagrangeMultiplier", "Train/Epoch",
              "Train/KL", "Train/Entropy", "Train/StopIter", "Train/PolicyStd", "Train/LR", "Loss/Loss_pi",
              "Loss/Loss_reward_critic", "Loss/Loss_cost_critic", "TotalEnvSteps", "Time/FPS", "Time/Total"):
        assert c in cols, c
    assert [e for e, _ in ckpt.list_checkpoints(run)] == [4, 5]  # every 2 epochs + the end, last two kept
    # OmniSafe's linear decay of the actor's lr, logged after the scheduler step
    np.testing.assert_allclose([r["Train/LR"] for r in rows], [3e-4 * (1 - (e + 1) / 5) for e in range(5)],
                               rtol=1e-6, atol=1e-12)


def test_tensorboard_events_mirror_progress(runs):
    from exotherm.experiments.tensorboard import EVENT_FILE, read_events

    for ra, rb in zip(runs["a"], runs["b"], strict=True):
        _, rows = read_progress(ra / "progress.csv")
        ev_a, ev_b = read_events(ra / EVENT_FILE), read_events(rb / EVENT_FILE)  # CRCs checked
        assert [s for s, _ in ev_a] == [r["TotalEnvSteps"] for r in rows] == [s for s, _ in ev_b]
        for (_, sa), (_, sb), row in zip(ev_a, ev_b, rows, strict=True):
            assert sa["Metrics/EpRet"] == np.float32(row["Metrics/EpRet"])
            assert {k: v for k, v in sa.items() if k not in TIME} == {k: v for k, v in sb.items() if k not in TIME}


def test_same_seed_same_progress(runs):
    for ra, rc in zip(runs["a"], runs["c"], strict=True):
        assert _progress_wo_time(ra) == _progress_wo_time(rc)
    # different seeds differ
    assert _progress_wo_time(runs["a"][0])[1] != _progress_wo_time(runs["a"][1])[1]


def test_resume_equals_uninterrupted(runs):
    info = runs["interrupted"]
    assert info == {"done": False, "ckpt": 2, "rows": 3}
    for ra, rb in zip(runs["a"], runs["b"], strict=True):
        assert (rb / "done.json").exists()
        la, lb = _final_leaves(ra), _final_leaves(rb)
        assert la.keys() == lb.keys()
        for k in la:
            np.testing.assert_array_equal(la[k], lb[k], err_msg=k)  # bit-identical
        assert _progress_wo_time(ra) == _progress_wo_time(rb)


class _Killed(Exception):
    pass


def test_killed_right_after_a_checkpoint_resumes(runs, tmp_path, monkeypatch):
    """A process that dies just after writing a checkpoint (the two-node Ray test's killed worker did,
    once in three CI runs) must leave a run that resumes: progress.csv is written before the checkpoint,
    so it is never behind it.  With csv_every_s huge the CSV is written only at checkpoint epochs."""
    from exotherm.experiments import train as train_mod

    save, calls = ckpt.save, []

    def save_then_die(path, epoch, carry):
        save(path, epoch, carry)
        calls.append(epoch)
        if epoch == 4:  # the second checkpoint of seed 0: its progress.csv must already hold 4 epochs
            raise _Killed

    monkeypatch.setattr(train_mod.ckpt, "save", save_then_die)
    with pytest.raises(_Killed):
        _train(tmp_path, csv_every_s=1e9)
    run0 = tmp_path / "PPOLag" / "seed-0"
    assert ckpt.latest(run0)[0] == 4 and len(read_progress(run0 / "progress.csv")[1]) == 4
    monkeypatch.setattr(train_mod.ckpt, "save", save)
    resumed = _train(tmp_path)  # raised "the training history cannot be rebuilt" with the old order
    for ra, rb in zip(runs["a"], resumed, strict=True):
        la, lb = _final_leaves(ra), _final_leaves(rb)
        for k in la:
            np.testing.assert_array_equal(la[k], lb[k], err_msg=k)
        assert _progress_wo_time(ra) == _progress_wo_time(rb)


def test_finished_run_is_not_retrained(runs):
    run = runs["a"][0]
    before = {p.name: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()}
    _train(runs["base"] / "a")
    after = {p.name: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()}
    assert before == after


def test_load_policy_acts_in_gymnasium_env(runs):
    from exotherm.algos import networks as nets
    from exotherm.algos.engine import Engine
    from exotherm.algos.normalize import norm_apply
    from exotherm.experiments.train import resolve_config

    run = runs["a"][0]
    policy = exotherm.load_policy(run)
    env = gym.make("exotherm/UnstableCSTR-v0")
    obs, _ = env.reset(seed=3)
    assert policy(obs).shape == (1,)
    for _ in range(5):
        obs, *_ = env.step(policy(obs))
    # the same action as the trained actor on the normalised observation
    cfg = resolve_config("PPOLag", SEEDS, STEPS, SMALL)
    template = jax.tree_util.tree_map(lambda x: np.asarray(x[0]), Engine(cfg).init([0]))
    _, carry = ckpt.load(ckpt.latest(run)[1], template)
    mean, _ = nets.actor_dist(carry.algo.params.actor, norm_apply(carry.norms.obs, obs.astype(np.float32)))
    np.testing.assert_allclose(policy(obs), np.asarray(mean), rtol=1e-5, atol=1e-6)
    with pytest.raises(FileNotFoundError):
        exotherm.load_policy(runs["base"] / "nothing")


def test_seed_specs():
    assert parse_seeds("0-8") == list(range(9))
    assert parse_seeds("0,3,5") == [0, 3, 5]
    assert parse_seeds("0-2,7") == [0, 1, 2, 7]
    for bad in ("", "a", "3-1", "1,1", "-1", "0-"):
        with pytest.raises(ValueError):
            parse_seeds(bad)


@pytest.mark.parametrize("args, needle", [
    (["--algo", "PPOX", "--seeds", "0"], "PPOX"),
    (["--algo", "PPOLag", "--seeds", "0-x"], "0-x"),
    (["--algo", "PPOLag", "--seeds", "0", "--set", "algo_cfgs.clipp=0.2"], "algo_cfgs.clipp"),
    (["--algo", "PPOLag", "--seeds", "0", "--total-steps", "0"], "total steps"),
    (["--algo", "PPOLag", "--seeds", "0", "--total-steps=-5e3"], "total steps"),
])
def test_cli_bad_input_writes_nothing(tmp_path, capsys, args, needle):
    out = tmp_path / "out"
    assert main(["train", *args, "--out", str(out), "--no-progress"]) == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()


def test_cli_train(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["train", "--algo", "PPOLag", "--seeds", "0,1", "--total-steps", "1.5e3", "--out", str(out),
            "--no-progress"]
    for k, v in SMALL.items():
        argv += ["--set", f"{k}={v}"]
    assert main(argv) == 0
    assert (out / "PPOLag" / "seed-1" / "done.json").exists()
    assert str(out / "PPOLag" / "seed-0") in capsys.readouterr().out


def test_fused_update_equals_generic_update():
    """The stacked actor+critics update (fused_update) computes the generic minibatch_update's update."""
    import jax.numpy as jnp

    from exotherm.algos import common, fused_update, ppo_lag
    from exotherm.experiments.train import resolve_config

    # 3 update iterations (the default's 40 unroll into a program that takes ~10 s to compile twice)
    cfg = resolve_config("PPOLag", [0], None, {"algo_cfgs.steps_per_epoch": 300, "algo_cfgs.update_iters": 3})
    st = ppo_lag.init(jax.random.PRNGKey(0), cfg, 3, 1)
    ks = jax.random.split(jax.random.PRNGKey(1), 9)
    n = 300  # 2 full minibatches + one of 44 rows
    batch = common.Batch(jax.random.normal(ks[0], (n, 3)), jax.random.normal(ks[1], (n, 1)),
                         jax.random.normal(ks[2], (n,)) - 1.4, *(jax.random.normal(ks[3 + i], (n,)) for i in range(5)),
                         jnp.float32(150.0), jnp.float32(150.0), jnp.float32(150.0), jnp.int32(3))

    assert fused_update.can_fuse(ppo_lag.actor_loss, cfg, True, 1)

    def run(update):
        f = jax.jit(lambda s: update(jax.random.PRNGKey(2), s, batch, cfg, ppo_lag.actor_loss,
                                     ctx=(cfg, jnp.float32(0.3))))
        return f(st)

    s1, m1 = run(fused_update.minibatch_update)
    s2, m2 = run(common.minibatch_update)
    assert jax.tree_util.tree_structure(s1) == jax.tree_util.tree_structure(s2)
    for x, y in zip(jax.tree_util.tree_leaves(s1), jax.tree_util.tree_leaves(s2), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)
    assert m1.keys() == m2.keys()
    for k in m1:
        np.testing.assert_allclose(float(m1[k]), float(m2[k]), rtol=1e-5, atol=1e-6, err_msg=k)
    assert float(m1["Train/StopIter"]) >= 1


def test_refuses_an_omnisafe_run_folder(tmp_path):
    run = tmp_path / "PPOLag" / "seed-0"
    run.mkdir(parents=True)
    meta = {"algo": "PPOLag", "seed": 0, "backend": "omnisafe"}
    (run / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="holds a run of the omnisafe backend; the JAX engine cannot resume it"):
        _train(tmp_path)
    assert sorted(p.name for p in run.iterdir()) == ["meta.json"]  # nothing written or overwritten
    assert json.loads((run / "meta.json").read_text()) == meta

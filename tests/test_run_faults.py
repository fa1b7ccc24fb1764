"""Damaged run folders, filesystem errors and the command line's edges (issue 13, items 3-6 and rough edges)."""

from __future__ import annotations

import json
import os
import shutil
import stat
from pathlib import Path

import numpy as np
import pytest

import exotherm
from exotherm.cli import main
from exotherm.experiments import checkpoint as ckpt
from exotherm.experiments.train import resolve_config, train
from exotherm.rundir import atomic
from exotherm.rundir.layout import read_progress
from fake_runs import make_study

SMALL = {"algo_cfgs.steps_per_epoch": 300, "logger_cfgs.save_model_freq": 2}  # 5 epochs, checkpoints at 2, 4, 5
STEPS = 1500
SEEDS = [0, 1]
TIME = ("Time/Total", "Time/Epoch", "Time/FPS")
READ_ONLY = Path("/sys/exotherm-read-only-probe")  # /sys refuses new entries, even to root


def _train(out, **kw):
    return train("PPOLag", seeds=SEEDS, out=out, total_steps=STEPS, overrides=SMALL, progress=False, **kw)


def _final(run: Path) -> dict[str, np.ndarray]:
    epoch, path = ckpt.latest(run)
    assert epoch == 5
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _progress(run: Path):
    _, rows = read_progress(run / "progress.csv")
    return [{k: v for k, v in r.items() if k not in TIME} for r in rows]


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def jobs(tmp_path_factory):
    base = tmp_path_factory.mktemp("faults")
    ref = _train(base / "ref")  # uninterrupted
    killed = base / "killed"  # "killed" after 4 epochs: checkpoints at epochs 2 and 4 of both seeds
    _train(killed, stop_after_epochs=4, csv_every_s=0.0)
    for s in SEEDS:
        assert [e for e, _ in ckpt.list_checkpoints(killed / "PPOLag" / f"seed-{s}")] == [2, 4]
    return {"base": base, "ref": ref, "killed": killed}


def _copy_killed(jobs, name: str) -> Path:
    dst = jobs["base"] / name
    shutil.copytree(jobs["killed"], dst)
    return dst


# -- item 3: a truncated checkpoint / policy.npz ---------------------------------------------------------------

def test_truncated_checkpoint_falls_back_to_newest_intact_one(jobs, capsys):
    out = _copy_killed(jobs, "trunc")
    bad = out / "PPOLag" / "seed-0" / "checkpoints" / "epoch-000004.npz"
    os.truncate(bad, 30000)
    runs = _train(out)
    err = capsys.readouterr().err
    assert f"checkpoint {bad} is damaged" in err and "resuming from epoch-000002.npz" in err
    assert len([ln for ln in err.splitlines() if "damaged" in ln]) == 1
    assert bad.with_name(bad.name + ".damaged").exists()
    # seed 0 went back to epoch 2, seed 1 with it (item 5): the same numbers as the uninterrupted job
    for r, ref in zip(runs, jobs["ref"], strict=True):
        a, b = _final(r), _final(ref)
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
        assert _progress(r) == _progress(ref)


def test_no_intact_checkpoint_is_one_line_naming_the_file(jobs, capsys):
    out = _copy_killed(jobs, "trunc-all")
    run0 = out / "PPOLag" / "seed-0"
    for _, p in ckpt.list_checkpoints(run0):
        os.truncate(p, 1000)
    before = _snapshot(out)
    argv = ["train", "--algo", "PPOLag", "--seeds", "0-1", "--total-steps", str(STEPS), "--out", str(out),
            "--no-progress"] + [f"--set={k}={v}" for k, v in SMALL.items()]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no intact checkpoint" in err and "epoch-000004.npz is damaged" in err
    assert _snapshot(out) == before  # nothing written


def test_truncated_policy_npz_in_load_policy_and_evaluate(jobs, tmp_path, capsys):
    out = tmp_path / "study"
    shutil.copytree(jobs["ref"][0].parent, out / "PPOLag")
    pol = out / "PPOLag" / "seed-1" / "policy.npz"
    os.truncate(pol, pol.stat().st_size // 3)
    with pytest.raises(ValueError, match=f"policy {pol} is damaged"):
        exotherm.load_policy(pol.parent)
    before = _snapshot(out)
    assert main(["evaluate", str(out), "--episodes", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(pol) in err and "damaged" in err
    assert _snapshot(out) == before  # no eval folder of seed 0 either


# -- item 4: a deleted or cut progress.csv --------------------------------------------------------------------

@pytest.mark.parametrize("damage", ["delete", "cut"])
def test_lost_history_is_refused_before_anything_is_written(jobs, damage):
    out = _copy_killed(jobs, f"history-{damage}")
    prog = out / "PPOLag" / "seed-0" / "progress.csv"
    if damage == "delete":
        prog.unlink()
    else:  # the header and epoch 0 only
        prog.write_text("\n".join(prog.read_text().splitlines()[:2]) + "\n")
    before = _snapshot(out)
    with pytest.raises(ValueError, match=r"seed-0: progress.csv (is missing|holds epochs 0) but the checkpoint is "
                                         r"at epoch 4 \(epochs 0-3 expected\)"):
        _train(out)
    assert _snapshot(out) == before
    assert not (out / "PPOLag" / "seed-0" / "done.json").exists()


# -- item 5: seeds of one job stopped at different epochs ------------------------------------------------------

def test_seeds_at_different_epochs_resume_together_bit_identical(jobs, capsys):
    out = _copy_killed(jobs, "split")
    # a kill between the two seeds' checkpoint writes at epoch 4: seed 1's is not there
    (out / "PPOLag" / "seed-1" / "checkpoints" / "epoch-000004.npz").unlink()
    runs = _train(out)
    assert "seed 0: resuming from epoch 2 (not 4)" in capsys.readouterr().out
    for r, ref in zip(runs, jobs["ref"], strict=True):
        a, b = _final(r), _final(ref)
        assert all(np.array_equal(a[k], b[k]) for k in a), r
        assert _progress(r) == _progress(ref)
        assert (r / "done.json").exists()


def test_killed_between_done_files_finishes_on_rerun(jobs):
    out = jobs["base"] / "done-split"
    shutil.copytree(jobs["ref"][0].parent.parent, out)
    (out / "PPOLag" / "seed-1" / "done.json").unlink()
    _train(out)
    assert json.loads((out / "PPOLag" / "seed-1" / "done.json").read_text())["epochs"] == 5


# -- item 6: filesystem errors: one line, nothing half-written, checked before the work -----------------------

def _one_line_error(capsys, *needles):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, (n, err)


@pytest.fixture
def a_file(tmp_path):
    f = tmp_path / "a-file"
    f.write_text("keep me\n")
    return f


def test_read_only_location_is_really_read_only():
    with pytest.raises(OSError):
        READ_ONLY.mkdir()


@pytest.mark.parametrize("where", ["file", "read-only"])
def test_train_out_not_a_writable_folder(where, a_file, capsys):
    out = a_file if where == "file" else READ_ONLY
    assert main(["train", "--algo", "PPOLag", "--seeds", "0", "--total-steps", "600", "--out", str(out),
                 "--no-progress", "--set", "algo_cfgs.steps_per_epoch=300"]) != 0
    _one_line_error(capsys, str(out), "is a file, not a folder" if where == "file" else "not writable")
    assert a_file.read_text() == "keep me\n"


@pytest.mark.parametrize("where", ["file", "read-only"])
def test_simulate_out_not_a_writable_folder(where, a_file, capsys):
    out = a_file if where == "file" else READ_ONLY / "sim"
    assert main(["simulate", "--out", str(out)]) != 0
    _one_line_error(capsys, str(out))
    assert a_file.read_text() == "keep me\n"


@pytest.mark.parametrize("where", ["file", "read-only"])
def test_reproduce_out_not_a_writable_folder(where, a_file, capsys):
    out = a_file if where == "file" else READ_ONLY
    assert main(["reproduce", "--preset", "quick", "--algos", "PPO", "--seeds", "0", "--total-steps", "1e4",
                 "--out", str(out), "--no-progress"]) != 0
    _one_line_error(capsys, str(out))


@pytest.mark.parametrize("where", ["file", "read-only"])
def test_evaluate_out_not_a_writable_folder_writes_nothing(where, a_file, tmp_path, capsys):
    study = make_study(tmp_path / "study")
    before = _snapshot(study)
    out = a_file if where == "file" else READ_ONLY
    assert main(["evaluate", str(study), "--episodes", "2", "--out", str(out)]) != 0
    _one_line_error(capsys, str(out))
    assert _snapshot(study) == before  # no seed's eval folder written before the baseline's failure


@pytest.mark.parametrize("where", ["file", "read-only"])
def test_report_out_not_a_writable_folder(where, a_file, tmp_path, capsys):
    study = make_study(tmp_path / "study")
    out = a_file if where == "file" else READ_ONLY
    assert main(["report", str(study), "-o", str(out)]) != 0
    _one_line_error(capsys, str(out))


def test_oserror_during_work_is_one_line(monkeypatch, capsys):
    import exotherm.experiments.simulate as sim

    def full(*a, **k):
        raise OSError(28, "No space left on device", "runs/x/episode.png")

    monkeypatch.setattr(sim, "simulate_episode", full)
    assert main(["simulate"]) == 1
    _one_line_error(capsys, "No space left on device", "runs/x/episode.png")


# -- rough edges: Ctrl-C, one --set vocabulary, unfinished runs in tables, file modes ---------------------------

def test_ctrl_c_is_one_line_and_exit_130(monkeypatch, capsys):
    import exotherm.experiments.train as tr

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(tr, "train", interrupted)
    assert main(["train", "--algo", "PPO", "--seeds", "0", "--no-progress"]) == 130
    _one_line_error(capsys, "interrupted", "rerun the same command to resume")


def test_train_set_cost_limit_alias():
    assert resolve_config("PPOLag", [0], None, ["cost_limit=40"]).lagrange_cfgs.cost_limit == 40
    assert resolve_config("CPO", [0], None, ["cost_limit=40"]).algo_cfgs.cost_limit == 40
    with pytest.raises(ValueError, match="cost_limit: PPO has no cost limit"):
        resolve_config("PPO", [0], None, ["cost_limit=40"])


def test_train_cli_accepts_cost_limit(monkeypatch, capsys):
    import exotherm.experiments.train as tr

    seen = {}

    def fake_train(algo, seeds, out, total_steps, overrides, progress):
        seen["cfg"] = resolve_config(algo, seeds, total_steps, overrides)
        return []

    monkeypatch.setattr(tr, "train", fake_train)
    assert main(["train", "--algo", "PPOLag", "--seeds", "0", "--set", "cost_limit=40", "--no-progress"]) == 0
    assert seen["cfg"].cost_limit == 40


def test_unfinished_runs_are_flagged_in_tables(tmp_path, capsys):
    from exotherm.reports import tables
    from exotherm.reports.study import load_study

    study_dir = make_study(tmp_path / "study")
    for run in sorted(study_dir.glob("*/seed-*")):
        (run / "meta.json").write_text(json.dumps({"algo": run.parent.name, "seed": int(run.name[5:])}))
        if run != study_dir / "PPO" / "seed-1":
            (run / "done.json").write_text("{}")
    assert main(["evaluate", str(study_dir), "--episodes", "2"]) == 0
    assert "1 run(s) had not finished training" in capsys.readouterr().out
    study = load_study(study_dir)
    t4, t5 = tables.table4(study).to_markdown(), tables.table5(study).to_markdown()
    assert "| PPO |" in t4 and "| 2 (1 unfinished) |" in t4
    assert "UNFINISHED training runs (no done.json): PPO seed(s) 1" in t4
    assert "2 × 2 (1 unfinished)" in t5 and "UNFINISHED training when evaluated (no done.json): PPO seed(s) 1" in t5
    assert "PPO-Lag | " in t5 and "| 2 × 2 |" in t5  # the finished algorithm is not flagged


@pytest.mark.parametrize("umask", [0o022, 0o027])
def test_files_respect_the_umask(umask, tmp_path):
    old = os.umask(umask)
    try:
        atomic.atomic_write_text(tmp_path / "a.txt", "x")
        from exotherm.experiments.simulate import atomic_write_bytes as sim_write

        sim_write(tmp_path / "b.bin", b"x")
        (tmp_path / "plain.txt").write_text("x")
    finally:
        os.umask(old)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in tmp_path.iterdir()}
    assert modes == {"a.txt": 0o666 & ~umask, "b.bin": 0o666 & ~umask, "plain.txt": 0o666 & ~umask}


def test_training_and_evaluation_files_share_one_mode(jobs, capsys):
    run = jobs["ref"][0]
    assert main(["evaluate", str(run.parent), "--episodes", "2", "--out", str(jobs["base"] / "pi")]) == 0
    files = [p for p in run.rglob("*") if p.is_file()]
    modes = {stat.S_IMODE(p.stat().st_mode) for p in files}
    assert len(files) > 8 and modes == {atomic.file_mode()}, {p.name: oct(stat.S_IMODE(p.stat().st_mode))
                                                              for p in files}

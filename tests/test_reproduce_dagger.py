"""``exotherm reproduce`` with DAgger and APG: the oracle stage first, DAgger's expert the eval-mode folder
(a path relative to the reproduction, so a moved folder resumes), both trained, evaluated and in the report;
DAgger without an oracle refused in one line before anything is written; whole-episode epochs.

The end-to-end case is tiny (one seed, 2 epochs of 120 steps, horizon 60, an 11-point oracle grid with two
multipliers) and still minutes on a busy 2-core machine: it is marked slow.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from call_counter import Counter
from exotherm.experiments import oracle as oracle_mod
from exotherm.experiments import reproduce as rp
from exotherm.experiments import sweep
from exotherm.experiments import train as train_mod
from exotherm.experiments.reproduce import presets, stages
from exotherm.experiments.sweep import ray_driver
from exotherm.rundir import layout

H = 60
TINY = {"sets": {"steps_per_epoch": 2 * H, "save_model_freq": 1, "episodes": 2, "horizon": H, "reps": 20,
                 "oracle": "coarse", "task.horizon": H, "algo_cfgs.truncation_length": 30,
                 "algo_cfgs.update_iters": 2, "algo_cfgs.batch_size": 64},
        "algos": "DAgger,APG", "seeds": "0", "total_steps": 4 * H}
TINY_ORACLE = (11, 4.0, 9, (0.0, 10.0))  # C_A points, T spacing [K], actions, lambdas: seconds to solve


def _run(out: Path, mp: pytest.MonkeyPatch, **kw):
    mp.setitem(presets.ORACLE_LEVELS, "coarse", TINY_ORACLE)
    counts = {"train": Counter(train_mod.train), "oracle": Counter(oracle_mod.run_oracle)}
    mp.setattr(train_mod, "train", counts["train"])
    mp.setattr(oracle_mod, "run_oracle", counts["oracle"])
    lines: list[str] = []
    res = rp.reproduce("quick", out=out, progress=False, echo=lines.append, **{**TINY, **kw})
    return res, lines, counts


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro-dagger") / "r"
    with pytest.MonkeyPatch.context() as mp:
        res, lines, counts = _run(out, mp)
    return out, res, lines, counts


@pytest.mark.slow
def test_dagger_and_apg_train_evaluate_and_report(first):
    out, res, lines, counts = first
    assert counts["train"].calls == 2 and counts["oracle"].calls == 2
    # the oracle stage comes before training: DAgger's expert exists when it trains
    first_oracle = next(i for i, s in enumerate(lines) if "oracle" in s)
    assert first_oracle < next(i for i, s in enumerate(lines) if "train 1/2" in s)
    units = {u["algo"]: u for u in json.loads((out / rp.REPRODUCE_FILE).read_text())["units"]}
    assert sorted(units) == ["APG", "DAgger"]
    assert units["DAgger"]["overrides"]["algo_cfgs.oracle"] == "runs/oracle/eval"  # relative: no absolute path
    for algo, u in units.items():
        run = out / u["dir"] / algo / "seed-0"
        assert layout.is_finished(run), run
        assert (run / layout.EVAL_DIR / layout.EPISODES_FILE).exists()
    report = out / rp.REPORT_DIR
    t5 = (report / "table5_evaluation.md").read_text()
    assert "| DAgger |" in t5 and "| APG |" in t5
    front = (report / "table_frontier.csv").read_text().splitlines()
    rows = [r.split(",")[:2] for r in front[1:]]
    # trained on the eval-mode task: evaluation rows only, not points of the train-mode frontier
    assert ["eval", "DAgger"] in rows and ["eval", "APG"] in rows
    assert ["train", "DAgger"] not in rows and ["train", "APG"] not in rows


@pytest.mark.slow
def test_rerun_and_a_moved_folder_recompute_nothing(first, tmp_path, monkeypatch):
    out, _, _, _ = first
    moved = tmp_path / "moved"
    shutil.copytree(out, moved)
    res, lines, counts = _run(moved, monkeypatch)
    assert counts["train"].calls == 0 and counts["oracle"].calls == 0
    inv = res.record["invocations"][-1]
    assert sorted(inv["skipped_training"]) == ["APG", "DAgger"] and inv["trained"] == []
    assert any("oracle eval mode: solved before, skipped" in s for s in lines)


@pytest.mark.slow
def test_ray_on_the_finished_folder_skips_every_unit(first, monkeypatch):
    import ray

    out, _, _, _ = first
    res, _, counts = _run(out, monkeypatch, ray=True)
    assert not ray.is_initialized() and counts["train"].calls == 0 and counts["oracle"].calls == 0
    assert res.record["invocations"][-1]["mode"] == "ray" and res.report.exists()


@pytest.mark.parametrize("kw, needle", [
    ({"sets": ["oracle=none"]}, "DAgger imitates the DP oracle that reproduce solves, and oracle=none solves none"),
    ({"sets": ["algo_cfgs.oracle=/somewhere"]}, "set.algo_cfgs.oracle: reproduce gives DAgger its expert itself"),
    ({"sets": ["horizon=60"]}, "DAgger imitates the eval-mode oracle, solved for the evaluation task, but trains on "
                               "another task or model (differs in horizon 300 there, 60 in the oracle)"),
])
def test_dagger_without_its_expert_is_refused_in_one_line(tmp_path, kw, needle):
    out = tmp_path / "never"
    with pytest.raises(ValueError) as e:
        rp.reproduce("quick", out=out, progress=False, echo=lambda s: None, algos="PPO,DAgger", **kw)
    assert needle in str(e.value) and "\n" not in str(e.value)
    assert not out.exists()


def test_cli_refuses_dagger_with_oracle_none_before_anything_runs(tmp_path, capsys):
    from exotherm.cli import main

    out = tmp_path / "x"
    assert main(["reproduce", "--preset", "quick", "--algos", "PPO,DAgger", "--set", "oracle=none",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("exotherm reproduce: error: DAgger imitates") and len(err.splitlines()) == 1
    assert not out.exists()


def test_whole_episode_learners_get_whole_episodes_and_dagger_its_expert():
    p = rp.resolve_preset("quick", algos="PPO,DAgger,APG")
    assert stages.steps_per_epoch(p) == {"PPO": 5000, "DAgger": 4800, "APG": 4800}
    _, units = rp.plan(p)
    by = {u.algo: u for u in units}
    assert by["PPO"].overrides["algo_cfgs.steps_per_epoch"] == 5000 and by["PPO"].epochs == 80
    assert by["DAgger"].overrides["algo_cfgs.steps_per_epoch"] == 4800 and by["DAgger"].epochs == 83
    assert by["DAgger"].overrides["algo_cfgs.oracle"] == "runs/oracle/eval"
    assert by["DAgger"].inputs == ("runs/oracle/eval",) and by["PPO"].inputs == () and by["APG"].inputs == ()
    assert "algo_cfgs.oracle" not in by["APG"].overrides
    # the oracle's tasks: the RL unit's in train mode, the protocol's task of it in eval mode
    tasks = stages.oracle_tasks(units, p)
    assert tasks["train"][0].mode == "train" and tasks["eval"][0].mode == "eval"
    assert stages.steps_per_epoch(rp.resolve_preset("quick", algos="PPO,PPOLag")) == 5000  # unchanged
    # only whole-episode learners: their common value, not the preset's 5000 (DAgger refuses 5000)
    only = rp.resolve_preset("quick", algos="DAgger,APG")
    assert stages.steps_per_epoch(only) == 4800
    assert {u.overrides["algo_cfgs.steps_per_epoch"] for u in rp.plan(only)[1]} == {4800}


def test_sweep_set_takes_a_value_per_algorithm():
    spec = sweep.load_spec({"algorithms": ["PPO", "DAgger"], "seeds": [0], "total_steps": 6000,
                            "set": {"algo_cfgs.steps_per_epoch": {"PPO": 1000, "DAgger": 600}}})
    assert {u.algo: u.overrides["algo_cfgs.steps_per_epoch"] for u in sweep.plan_units(spec)} == {
        "PPO": 1000, "DAgger": 600}
    with pytest.raises(ValueError, match="set.algo_cfgs.steps_per_epoch must be a value or a mapping of algorithms"):
        sweep.load_spec({"algorithms": ["PPO"], "seeds": [0], "set": {"algo_cfgs.steps_per_epoch": {"CPO": 10}}})


def test_a_gathered_unit_gets_its_inputs_before_it_runs(tmp_path):
    """The driver reads the folders the jobs read (DAgger's oracle); the task writes them into the scratch."""
    root, work = tmp_path / "out", tmp_path / "scratch"
    (root / "runs" / "oracle" / "eval").mkdir(parents=True)
    (root / "runs" / "oracle" / "eval" / "summary.json").write_text("{}")
    (root / "runs" / "oracle" / "train").mkdir()
    (root / "runs" / "oracle" / "train" / "summary.json").write_text("[]")
    seen = {}

    class Job:
        uid, num_cpus, num_gpus, compile_cache, inputs = "j", 1.0, 0.0, False, ("runs/oracle/eval",)

        def run(self, w, report=None):
            seen["files"] = sorted(p.relative_to(w).as_posix() for p in w.rglob("*") if p.is_file())

        def files(self, w):
            return {}

    files = ray_driver.input_files([Job()], root)
    assert files == {"runs/oracle/eval/summary.json": b"{}"}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ray_driver, "scratch_root", lambda out, host: work)
        ray_driver._job_task(Job(), str(root), "gather", "token", "host", None, files)
    assert seen["files"] == ["runs/oracle/eval/summary.json"]
    with pytest.raises(ValueError, match="which does not exist"):
        ray_driver.input_files([Job()], tmp_path / "elsewhere")

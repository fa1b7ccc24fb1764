"""``exotherm reproduce``: a tiny preset end to end (train, evaluate, report), a rerun that
recomputes nothing, an interrupted run that resumes from its checkpoints, ``--ray`` on a
finished folder, and bad input that writes nothing.

Every training job here has the same config and seed count (PPO/PPOLag, 2 seeds, 2 epochs of
200 steps), so the engine compiles each algorithm once for the whole module.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from call_counter import Counter
from exotherm.algos import registry
from exotherm.experiments import evaluate as ev
from exotherm.experiments import reproduce as rp
from exotherm.experiments import sweep
from exotherm.experiments import train as train_mod
from exotherm.rundir import layout
from exotherm.rundir.layout import read_progress

TINY = {"sets": {"steps_per_epoch": 200, "save_model_freq": 1, "algo_cfgs.update_iters": 2, "episodes": 4,
                 "horizon": 60, "reps": 20, "oracle": "none"},
        "algos": "PPO,PPOLag", "seeds": "0-1", "total_steps": 400}


def _run(out: Path, **kw):
    args = {**TINY, **kw}
    lines: list[str] = []
    res = rp.reproduce("quick", out=out, progress=False, echo=lines.append, **args)
    return res, lines


def _patch_counters(mp: pytest.MonkeyPatch) -> dict[str, Counter]:
    c = {"train": Counter(train_mod.train), "evaluate": Counter(ev.evaluate_runs),
         "baseline": Counter(sweep.run_baseline)}
    mp.setattr(train_mod, "train", c["train"])
    mp.setattr(ev, "evaluate_runs", c["evaluate"])
    mp.setattr(sweep, "run_baseline", c["baseline"])
    return c


def _results(out: Path) -> dict[Path, int]:
    """mtime_ns of every training and evaluation result below ``out/runs``."""
    keep = ("progress.csv", "policy.npz", "done.json", "episodes.parquet", "trajectories.parquet")
    return {p: p.stat().st_mtime_ns for p in (out / "runs").rglob("*")
            if p.is_file() and (p.name in keep or p.suffix == ".npz")}


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro") / "quick"
    with pytest.MonkeyPatch.context() as mp:
        counts = _patch_counters(mp)
        res, lines = _run(out)
    return out, res, lines, counts


@pytest.mark.slow
def test_end_to_end_writes_runs_evaluations_and_report(first):
    out, res, lines, counts = first
    assert counts["train"].calls == 2 and counts["evaluate"].calls == 2 and counts["baseline"].calls == 1
    units = {u["algo"]: u for u in json.loads((out / rp.REPRODUCE_FILE).read_text())["units"]}
    assert sorted(units) == ["PPO", "PPOLag"]
    for algo, u in units.items():
        for s in (0, 1):
            run = out / u["dir"] / algo / f"seed-{s}"
            assert (run / "done.json").exists(), run
            assert (run / layout.EVAL_DIR / layout.EPISODES_FILE).exists()
            assert json.loads((run / layout.EVAL_DIR / layout.EVAL_META_FILE).read_text())["episodes"] == 4
    assert len(list((out / "runs").glob(f"{layout.BASELINE_DIR}-*/eval/{layout.EPISODES_FILE}"))) == 1
    report = out / rp.REPORT_DIR
    assert res.report == report / "report.html" and res.report.exists()
    for name in ("table4_training.md", "table5_evaluation.md", "figure1_training.png", "figure2_evaluation.png"):
        assert (report / name).exists(), name
    page = res.report.read_text()
    assert "Pipeline stages" in page and "preset quick" in page
    # stages, progress
    assert any("train 1/2: PPO" in s for s in lines) and any("evaluate 3/3: PI baseline" in s for s in lines)
    assert "train" in res.summary() and "report" in res.summary()


@pytest.mark.slow
def test_record_holds_preset_stage_times_and_versions(first):
    out, res, _, _ = first
    rec = json.loads((out / rp.REPRODUCE_FILE).read_text())
    assert rec["status"] == "complete"
    p = rec["preset"]
    assert p["name"] == "quick" and p["algorithms"] == ["PPO", "PPOLag"] and p["seeds"] == [0, 1]
    assert p["total_steps"] == 400 and p["steps_per_epoch"] == 200 and p["set"] == {"algo_cfgs.update_iters": 2}
    assert p["episodes"] == 4 and p["horizon"] == 60
    assert set(rec["stages"]) == {"train", "evaluate", "report"} and all(v > 0 for v in rec["stages"].values())
    inv = rec["invocations"][0]
    assert inv["trained"] == ["PPO", "PPOLag"] and set(inv["train_s"]) == {"PPO", "PPOLag"}
    for pkg in ("python", "exotherm", "jax", "numpy", "pandas"):
        assert pkg in rec["versions"]
    assert not list(out.glob(".*.tmp"))  # atomic writes leave no temporary files


@pytest.mark.slow
def test_rerun_recomputes_nothing(first, monkeypatch):
    out, _, _, _ = first
    before = _results(out)
    page_before = (out / rp.REPORT_DIR / "report.html").stat().st_mtime_ns
    counts = _patch_counters(monkeypatch)
    res, lines = _run(out)
    assert counts["train"].calls == 0 and counts["evaluate"].calls == 0 and counts["baseline"].calls == 0
    assert _results(out) == before
    assert (out / rp.REPORT_DIR / "report.html").stat().st_mtime_ns > page_before  # the report is rebuilt
    rec = json.loads((out / rp.REPRODUCE_FILE).read_text())
    assert len(rec["invocations"]) >= 2
    inv = rec["invocations"][-1]
    assert inv["trained"] == [] and inv["skipped_training"] == ["PPO", "PPOLag"]
    assert sorted(inv["skipped_evaluation"]) == ["PI", "PPO", "PPOLag"] and set(inv["stages"]) == {"report"}
    assert any("finished before, skipped" in s for s in lines)


@pytest.mark.slow
def test_ray_on_a_finished_folder_skips_every_unit(first, monkeypatch):
    import ray

    out, _, _, _ = first
    before = _results(out)
    counts = _patch_counters(monkeypatch)
    res, lines = _run(out, ray=True)
    assert not ray.is_initialized()  # nothing to run: no Ray instance started
    assert counts["train"].calls == 0 and _results(out) == before
    inv = res.record["invocations"][-1]
    assert inv["mode"] == "ray" and "train+evaluate (Ray)" in inv["stages"] and res.report.exists()


@pytest.mark.slow
def test_interrupted_run_resumes_from_checkpoints(tmp_path, monkeypatch):
    out = tmp_path / "r"
    real = train_mod.train

    def killed(*a, **k):  # the job is stopped after one of its two epochs, as by Ctrl-C
        real(*a, **k, stop_after_epochs=1)
        raise KeyboardInterrupt

    monkeypatch.setattr(train_mod, "train", killed)
    with pytest.raises(KeyboardInterrupt):
        _run(out, algos="PPO")
    rec = json.loads((out / rp.REPRODUCE_FILE).read_text())
    assert rec["status"] == "interrupted" and rec["stages"]["train"] > 0
    run = next((out / "runs").glob("PPO-*/PPO/seed-0"))
    assert not (run / "done.json").exists() and (run / "checkpoints" / "epoch-000001.npz").exists()

    counter = Counter(real)
    monkeypatch.setattr(train_mod, "train", counter)
    res, _ = _run(out, algos="PPO")
    assert counter.calls == 1 and (run / "done.json").exists()
    _, rows = read_progress(run / "progress.csv")
    assert [r["Train/Epoch"] for r in rows] == [0, 1]
    rec = json.loads((out / rp.REPRODUCE_FILE).read_text())
    assert [i["status"] for i in rec["invocations"]] == ["interrupted", "complete"]
    assert res.report.exists()


@pytest.mark.parametrize("preset, kw, needle", [
    ("paperz", {}, "unknown preset 'paperz'; known: paper, quick"),
    ("quick", {"algos": "PPO,PPOX"}, "unknown algorithm 'PPOX'"),
    ("quick", {"algos": "PPO,PPO"}, "an algorithm is repeated"),
    ("quick", {"seeds": "0-x"}, "bad seed spec '0-x'"),
    ("quick", {"seeds": "3-1"}, "is reversed"),
    ("quick", {"total_steps": "-5"}, "total steps must be a positive"),
    ("quick", {"sets": ["episodes=0"]}, "episodes must be an integer >= 1"),
    ("quick", {"sets": ["oracle=fine"]}, "oracle must be one of ['full', 'coarse', 'none'], got 'fine'"),
    ("quick", {"sets": ["num_cpus=0"]}, "num_cpus must be a finite number > 0"),
    ("quick", {"sets": ["seeds_per_unit=1.5"]}, "seeds_per_unit must be an integer >= 1 or null, got 1.5"),
    ("quick", {"sets": ["steps_per_epok=10"]}, "set.steps_per_epok: not a preset field"),
    ("quick", {"sets": ["algo_cfgs.clipp=0.2"]}, "set.algo_cfgs.clipp is not a config key"),
    ("quick", {"sets": ["algo_cfgs.steps_per_epoch=10"]}, "give it as the preset field steps_per_epoch"),
    ("quick", {"sets": ["noequals"]}, "must look like KEY=VALUE"),
    ("quick", {"address": "auto"}, "which needs ray=True"),
])
def test_bad_input_names_it_and_writes_nothing(tmp_path, preset, kw, needle):
    out = tmp_path / "never"
    with pytest.raises(ValueError) as e:
        rp.reproduce(preset, out=out, progress=False, echo=lambda s: None, **kw)
    assert needle in str(e.value)
    assert not out.exists()


@pytest.mark.slow
def test_a_folder_of_another_preset_is_refused(first):
    out, _, _, _ = first
    text = (out / rp.REPRODUCE_FILE).read_text()
    with pytest.raises(ValueError, match=r"holds a reproduction of another preset \(differs in: seeds"):
        _run(out, seeds="0-2")
    assert (out / rp.REPRODUCE_FILE).read_text() == text


def test_foreign_run_folders_are_refused(tmp_path):
    out = tmp_path / "r"
    (out / "runs" / "PPO-0123456789ab" / "PPO" / "seed-0").mkdir(parents=True)
    with pytest.raises(ValueError, match=r"holds run folders that are not this preset's \(PPO-0123456789ab\)"):
        _run(out)
    assert not (out / rp.REPRODUCE_FILE).exists()


def test_cli_errors_and_dry_run(tmp_path, capsys):
    from exotherm.cli import main

    assert main(["reproduce", "--preset", "nope", "--out", str(tmp_path / "x")]) == 2
    assert "exotherm reproduce: error: unknown preset 'nope'" in capsys.readouterr().err
    assert main(["reproduce", "--preset", "quick", "--seeds", "a", "--out", str(tmp_path / "x")]) == 2
    assert "bad seed spec 'a'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    assert main(["reproduce", "--preset", "paper", "--dry-run", "--algos", "PPO"]) == 0
    out = capsys.readouterr().out
    assert '"total_steps": 6000000' in out and "1200 epochs of PPO" in out


def test_presets_are_valid_data():
    paper, quick = rp.PRESETS["paper"], rp.PRESETS["quick"]
    assert paper.algorithms == registry.paper_five() + registry.beyond_paper() and paper.seeds == tuple(range(9))
    assert paper.total_steps == 6_000_000 and paper.steps_per_epoch is None and not paper.set  # Table 3 configs
    assert quick.algorithms == paper.algorithms and quick.steps_per_epoch == 5000
    assert quick.budget and "QUICK_BUDGET" not in quick.budget
    for p in (paper, quick):
        assert rp.validate_preset(p) == p


def test_an_overridden_preset_says_so_in_its_budget():
    p = rp.resolve_preset("paper", sets=["env_cfgs.task.termination_penalty=720000"], algos="PPO,PPOLag",
                          total_steps="2e6")
    assert p.budget.startswith(rp.PRESETS["paper"].budget)
    assert p.budget.endswith("OVERRIDDEN here: algorithms=PPO,PPOLag; total_steps=2000000; "
                             "env_cfgs.task.termination_penalty=720000")
    assert rp.resolve_preset("paper").budget == rp.PRESETS["paper"].budget  # nothing overridden, nothing added

"""Sweeps on Ray: spec validation, deterministic unit folders, an end-to-end tiny sweep on a local
Ray instance, a unit whose worker is killed mid-run, a stopped sweep resumed, and a rerun that
skips everything.  One Ray instance (2 CPUs) is shared by the module; the units share JAX's
persistent compilation cache so retries and resumptions do not compile again.
"""

from __future__ import annotations

import copy
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import ray  # noqa: F401  (a hard dependency: missing is an error, never a skip)

from exotherm.experiments import sweep as sw
from exotherm.rundir.layout import read_progress

BASE = {
    "name": "tiny",
    "algorithms": ["PPO", "PPOLag"],
    "seeds": [0, 1],
    "seeds_per_unit": 2,
    "total_steps": 400,
    "set": {"algo_cfgs.steps_per_epoch": 200, "algo_cfgs.update_iters": 2, "logger_cfgs.save_model_freq": 1},
    "grid": {"lagrange_cfgs.cost_limit": [40, 80]},
    "evaluate": {"episodes": 4, "horizon": 60},
}


def spec(**changes):
    d = copy.deepcopy(BASE)
    d.update(changes)
    return d


# ----------------------------------------------------------------------------- no Ray needed


@pytest.mark.parametrize("bad, needle", [
    ({"grdi": {}}, "unknown key 'grdi'"),
    ({"algorithms": ["PPO", "PPOX"]}, "unknown algorithm 'PPOX'"),
    ({"algorithms": []}, "algorithms must be a non-empty list"),
    ({"grid": {"lagrange_cfgs.cost_limit": []}}, "grid.lagrange_cfgs.cost_limit is an empty list"),
    ({"grid": {"lagrange_cfgs.cost_limt": [1]}}, "grid.lagrange_cfgs.cost_limt is not a config key"),
    ({"set": {"algo_cfgs.clipp": 0.2}}, "set.algo_cfgs.clipp is not a config key"),
    ({"grid": {"lagrange_cfgs.cost_limit": [40, -1]}}, "lagrange_cfgs.cost_limit must be a finite number >= 0"),
    ({"env": {"termination_penalti": [0, 1]}}, "env.termination_penalti is not a TaskConfig field"),
    ({"env": {"disturbance_magnitude": []}}, "env.disturbance_magnitude is an empty list"),
    ({"evaluate": {"episode": 3}}, "unknown key evaluate.episode"),
    ({"seeds": "0-x"}, "seeds:"),
    ({"seeds_per_unit": 0}, "seeds_per_unit must be an integer >= 1"),
    ({"storage": "nfs"}, "storage must be one of"),
    ({"set": {"train_cfgs.seeds": [0]}}, "seeds are given by the spec's 'seeds' key"),
    ({"niceness": 25}, "niceness must be an integer in 0..19"),
    ({"num_cpus": 0}, "num_cpus must be a finite number > 0"),
    ({"num_gpus": -1}, "num_gpus must be auto or a finite number >= 0"),
    ({"compile_cache": "yes"}, "compile_cache must be a bool"),
    ({"evaluate": {"episodes": 0}}, "evaluate.episodes must be an integer >= 1, got 0"),
])
def test_spec_errors_name_the_key(bad, needle):
    with pytest.raises(ValueError) as e:
        sw.load_spec(spec(**bad))
    assert needle in str(e.value)
    assert str(e.value).startswith("sweep spec:")


def test_plan_is_deterministic_and_deduplicated():
    s = sw.load_spec(spec(seeds="0-2", env={"termination_penalty": [0, 100]}))
    units = sw.plan_units(s)
    # PPO has no lagrange_cfgs.cost_limit: one config per env variant, not one per cost limit
    assert [(u.algo, dict(u.labels)) for u in units if u.seeds == (0, 1)] == [
        ("PPO", {"termination_penalty": 0.0}), ("PPO", {"termination_penalty": 100.0}),
        ("PPOLag", {"cost_limit": 40, "termination_penalty": 0.0}),
        ("PPOLag", {"cost_limit": 40, "termination_penalty": 100.0}),
        ("PPOLag", {"cost_limit": 80, "termination_penalty": 0.0}),
        ("PPOLag", {"cost_limit": 80, "termination_penalty": 100.0}),
    ]
    ppo = [u for u in units if u.algo == "PPO" and u.seeds == (0, 1)]
    assert ppo[0].variants == ("cost_limit=40,termination_penalty=0.0", "cost_limit=80,termination_penalty=0.0")
    # one PI baseline per env variant
    assert sorted(b.variants for b in sw.baseline_jobs(units)) == [
        ("cost_limit=40,termination_penalty=0.0", "cost_limit=80,termination_penalty=0.0"),
        ("cost_limit=40,termination_penalty=100.0", "cost_limit=80,termination_penalty=100.0")]
    assert sorted({u.seeds for u in units}) == [(0, 1), (2,)]
    assert [u.uid for u in units] == [u.uid for u in sw.plan_units(sw.load_spec(spec(
        seeds="0-2", env={"termination_penalty": [0, 100]})))]
    assert len({u.config_hash for u in units}) == 6
    assert all(u.overrides.get("env_cfgs.task.termination_penalty") in (0.0, 100.0) for u in units)


def test_config_hash_excludes_seeds_and_number_spelling():
    from exotherm.experiments.train import resolve_config

    a = resolve_config("PPOLag", [0, 1], 400, {"lagrange_cfgs.cost_limit": 40, "algo_cfgs.steps_per_epoch": 200})
    b = resolve_config("PPOLag", [5], "4e2", {"lagrange_cfgs.cost_limit": 40.0, "algo_cfgs.steps_per_epoch": 200})
    c = resolve_config("PPOLag", [0, 1], 400, {"lagrange_cfgs.cost_limit": 41, "algo_cfgs.steps_per_epoch": 200})
    assert sw.config_hash(a) == sw.config_hash(b) != sw.config_hash(c)
    assert len(sw.config_hash(a)) == 12


def test_cost_limit_alias_finds_the_section():
    assert sw.resolve_key("cost_limit", "PPOLag") == "lagrange_cfgs.cost_limit"
    assert sw.resolve_key("cost_limit", "PPO") is None
    units = sw.plan_units(sw.load_spec(spec(grid={"cost_limit": [40, 80]})))
    assert len(units) == 3


def test_example_spec_in_the_docs():
    path = Path(__file__).resolve().parents[1] / "docs" / "examples" / "sweep_cost_limits.yaml"
    units = sw.plan_units(sw.load_spec(path))
    assert len(units) == 96  # (PPO once per penalty + 5 algorithms x 3 cost limits) x 2 penalties x 3 chunks
    assert {u.seeds for u in units} == {(0, 1, 2), (3, 4, 5), (6, 7, 8)}


def test_task_options_request_gpus_only_where_the_cluster_has_them():
    units = sw.plan_units(sw.load_spec(spec()))
    (b,) = sw.baseline_jobs(units)
    u = units[0]
    cpu = sw.task_options(u, cluster_gpus=0, max_retries=3)
    assert (cpu["num_cpus"], cpu["num_gpus"], cpu["max_retries"], cpu["retry_exceptions"]) == (1.0, 0.0, 3, False)
    assert "runtime_env" not in cpu
    gpu = sw.task_options(u, cluster_gpus=2, max_retries=3, niceness=0)
    assert gpu["num_gpus"] == 1.0
    assert gpu["runtime_env"]["env_vars"] == {"RAY_worker_niceness": "0", "XLA_PYTHON_CLIENT_PREALLOCATE": "false"}
    frac = sw.task_options(sw.plan_units(sw.load_spec(spec(num_gpus=0.25)))[0], cluster_gpus=1, max_retries=0)
    assert frac["num_gpus"] == 0.25
    none = sw.task_options(sw.plan_units(sw.load_spec(spec(num_gpus=0)))[0], cluster_gpus=1, max_retries=0)
    assert none["num_gpus"] == 0.0 and none["runtime_env"]["env_vars"] == {"JAX_PLATFORMS": "cpu"}
    base = sw.task_options(b, cluster_gpus=4, max_retries=1)
    assert base["num_gpus"] == 0.0 and base["runtime_env"]["env_vars"] == {"JAX_PLATFORMS": "cpu"}


def test_gathered_files_stay_under_the_root(tmp_path):
    assert sw.write_unit_files({"a/b.txt": b"x"}, tmp_path) == 1
    assert (tmp_path / "a" / "b.txt").read_bytes() == b"x"
    with pytest.raises(ValueError, match="outside the output root"):
        sw.write_unit_files({"../evil.txt": b"x"}, tmp_path)


def test_cli_rejects_a_bad_spec(tmp_path, capsys):
    from exotherm.cli import main

    path = tmp_path / "bad.yaml"
    path.write_text("algorithms: [PPO]\nseeds: [0]\ngrid:\n  algo_cfgs.clip: []\n")
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "grid.algo_cfgs.clip is an empty list" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    good = tmp_path / "good.yaml"
    good.write_text("algorithms: [PPO, PPOLag]\nseeds: 0-3\nseeds_per_unit: 2\ngrid:\n  cost_limit: [40, 80]\n")
    assert main(["sweep", str(good), "--dry-run"]) == 0
    assert "6 unit(s)" in capsys.readouterr().out


# ----------------------------------------------------------------------------- on a local Ray instance


FAULT_MARKER = ".test-fault-injected"


def _kill_gathered_unit_once(spec, unit_root):
    """The fault (in a Ray worker): a gathered unit trains one epoch, then its worker dies, once.

    Only the ``faulted`` sweep gathers its files (storage: gather); the marker file, gathered back
    with the unit's files, lets the retry proceed."""
    import os
    import time

    from exotherm.experiments.train import train
    from exotherm.rundir import atomic, layout

    if not str(unit_root).startswith(os.environ[sw.SCRATCH_ENV]):
        return
    marker = unit_root / layout.UNITS_DIR / f"{spec.chunk}{FAULT_MARKER}"
    if marker.exists():
        return
    train(spec.algo, seeds=list(spec.seeds), out=unit_root, overrides=dict(spec.overrides), progress=False,
          stop_after_epochs=1)
    if not all(layout.is_finished(r) for r in spec.run_dirs(unit_root.parent.parent)):
        atomic.atomic_write_text(marker, f"killed after 1 epoch at {time.time():.3f}\n")
        os._exit(1)  # the worker dies mid-unit


def _install_fault_hook():
    """worker_process_setup_hook: every Ray worker of this module runs the fault hook above."""
    from exotherm.experiments.sweep import unit

    unit.before_training = _kill_gathered_unit_once


@pytest.fixture(scope="module")
def ray_local(tmp_path_factory):
    import sys

    import ray.cloudpickle

    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the hook travels by value
    scratch = tmp_path_factory.mktemp("scratch")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"JAX_COMPILATION_CACHE_DIR": str(scratch / "jax-cache"),
                                       sw.SCRATCH_ENV: str(scratch)},
                          "worker_process_setup_hook": _install_fault_hook})
    yield scratch
    ray.shutdown()


def _grid(d, out, **kw):
    s = sw.load_spec(d)
    return sw.run_grid(sw.plan_units(s), out, storage=s.storage, max_retries=s.max_retries, progress=False,
                       spec=s, **kw)


@pytest.fixture(scope="module")
def clean(ray_local, tmp_path_factory):
    out = tmp_path_factory.mktemp("clean")
    return _grid(spec(), out)


@pytest.fixture(scope="module")
def faulted(ray_local, clean, tmp_path_factory):
    """One unit, its worker killed after epoch 1 of 2, files gathered back to the driver."""
    out = tmp_path_factory.mktemp("faulted")
    d = spec(algorithms=["PPOLag"], grid={"lagrange_cfgs.cost_limit": [40]}, storage="gather")
    return _grid(d, out)


def _same_results(a: Path, b: Path) -> None:
    """Two run folders hold the same training and evaluation results (timings aside)."""
    import pandas as pd

    ca, ra = read_progress(a / "progress.csv")
    cb, rb = read_progress(b / "progress.csv")
    assert ca == cb and len(ra) == len(rb) == 2
    for x, y in zip(ra, rb, strict=True):
        assert {k: v for k, v in x.items() if not k.startswith("Time/")} == \
               {k: v for k, v in y.items() if not k.startswith("Time/")}
    for name in ("policy.npz", "checkpoints/epoch-000002.npz"):
        with np.load(a / name) as za, np.load(b / name) as zb:
            assert sorted(za.files) == sorted(zb.files)
            for k in za.files:
                np.testing.assert_array_equal(za[k], zb[k], err_msg=f"{name}:{k}")
    ea = pd.read_parquet(io.BytesIO((a / "eval" / "episodes.parquet").read_bytes()))
    eb = pd.read_parquet(io.BytesIO((b / "eval" / "episodes.parquet").read_bytes()))
    pd.testing.assert_frame_equal(ea, eb)
    fa = json.loads((a / "done.json").read_text())["final"]
    fb = json.loads((b / "done.json").read_text())["final"]
    assert fa == fb


@pytest.mark.slow
def test_tiny_sweep_end_to_end(clean):
    from exotherm.rundir.layout import find_run_dirs

    r = clean
    assert not r.failed, r.failed
    assert len(r.units) == 3 and len(r.baselines) == 1 and len(r.completed) == 4 and not r.skipped
    assert sorted(u.algo for u in r.units) == ["PPO", "PPOLag", "PPOLag"]
    for u in r.units:
        assert u.dirname == f"runs/{u.algo}-{u.config_hash}"
        assert sw.unit_finished(u, r.out_root)
        for run in u.run_dirs(r.out_root):
            _, rows = read_progress(run / "progress.csv")
            assert [row["Train/Epoch"] for row in rows] == [0.0, 1.0]
            assert (run / "done.json").exists() and (run / "policy.npz").exists()
            meta = json.loads((run / "eval" / "meta.json").read_text())
            assert (meta["episodes"], meta["horizon"], meta["seed"]) == (4, 60, int(run.name.split("-")[1]))
        unit = json.loads((r.out_root / u.dirname / sw.UNIT_FILE).read_text())
        assert unit["labels"] == dict(u.labels) and unit["config"]["algo"] == u.algo
        rec = json.loads(u.record_path(r.out_root).read_text())
        assert rec["attempts"] == 1 and rec["evaluated"]
    lag = {u.labels["cost_limit"]: u for u in r.units if u.algo == "PPOLag"}
    for limit, u in lag.items():
        cfg = json.loads(json.dumps(__import__("yaml").safe_load(
            (u.run_dirs(r.out_root)[0] / "config.yaml").read_text())))
        assert cfg["lagrange_cfgs"]["cost_limit"] == limit
    manifest = json.loads((r.out_root / sw.MANIFEST).read_text())
    assert sorted(e["unit"] for e in manifest["units"]) == sorted(u.uid for u in r.units)
    assert len(find_run_dirs([r.out_root / sw.RUNS_DIR])) == 6  # exotherm evaluate / report find each run once
    (b,) = r.baselines
    base = json.loads((r.out_root / sw.RUNS_DIR / b / "eval" / "meta.json").read_text())
    assert (base["algo"], base["kind"], base["episodes"]) == ("PI", "baseline", 4)


@pytest.mark.slow
def test_one_report_folder_per_grid_point(clean):
    from exotherm.reports.study import load_study

    views = sorted(p.name for p in (clean.out_root / sw.VIEWS_DIR).iterdir())
    assert views == ["cost_limit=40", "cost_limit=80"]
    for limit in (40, 80):
        st = load_study(clean.out_root / sw.VIEWS_DIR / f"cost_limit={limit}")
        assert st.train_algos == ["PPO", "PPOLag"]
        assert [run.seed for run in st.runs_of("PPOLag")] == [0, 1]
        assert {run.cost_limit for run in st.runs_of("PPOLag")} == {float(limit)}
        assert sorted(st.episodes["algo"].unique()) == ["PI", "PPO", "PPOLag"]


@pytest.mark.slow
def test_killed_worker_is_retried_and_results_match(clean, faulted, ray_local, monkeypatch):
    r = faulted
    assert not r.failed, r.failed
    (u,) = r.units
    assert sorted(r.completed) == sorted([u.uid, *r.baselines])
    # the worker died once (the marker came back with the gathered files) and the retry resumed
    marker = r.out_root / u.dirname / sw.UNITS_DIR / f"{u.chunk}{FAULT_MARKER}"
    assert marker.exists()
    attempts = (r.out_root / u.dirname / sw.UNITS_DIR / f"{u.chunk}.attempts").read_text().splitlines()
    assert len(attempts) == 3  # header + two attempts
    assert json.loads(u.record_path(r.out_root).read_text())["attempts"] == 2
    assert r.attempts[u.uid] == 2  # the driver saw both starts (its status line says "retried")
    # the retry resumed from the epoch-1 checkpoint in the node's scratch, it did not train epoch 1 again
    import socket

    monkeypatch.setenv(sw.SCRATCH_ENV, str(ray_local))  # as the workers had it
    scratch = sw.scratch_root(r.out_root, socket.gethostname()) / u.dirname
    retry_t = float(attempts[2].split(",")[0])
    assert len(list(scratch.glob(f"{u.algo}/seed-*"))) == 2
    for run in scratch.glob(f"{u.algo}/seed-*"):
        assert (run / "checkpoints" / "epoch-000001.npz").stat().st_mtime < retry_t
    # identical to the unkilled run of the same config in the clean sweep
    (twin,) = [v for v in clean.units if v.config_hash == u.config_hash]
    for a, b in zip(u.run_dirs(r.out_root), twin.run_dirs(clean.out_root), strict=True):
        _same_results(a, b)


@pytest.mark.slow
def test_stopped_sweep_resumes_from_checkpoints(clean, tmp_path):
    out = tmp_path / "resumed"
    shutil.copytree(clean.out_root, out)
    (stopped,) = [u for u in clean.units if u.algo == "PPO"]
    # as if the sweep had been stopped after the unit's first epoch
    for run in stopped.run_dirs(out):
        (run / "done.json").unlink()
        (run / "checkpoints" / "epoch-000002.npz").unlink()
        shutil.rmtree(run / "eval")
    stopped.record_path(out).unlink()
    first_rows = {run.name: read_progress(run / "progress.csv")[1][0] for run in stopped.run_dirs(out)}
    r = _grid(spec(), out)
    assert not r.failed, r.failed
    assert r.completed == [stopped.uid] and len(r.skipped) == 3
    for run, twin in zip(stopped.run_dirs(out), stopped.run_dirs(clean.out_root), strict=True):
        _same_results(run, twin)
        # epoch 0 came from the checkpoint, not from training it again (its wall times are kept)
        assert read_progress(run / "progress.csv")[1][0] == first_rows[run.name]


@pytest.mark.slow
def test_rerun_skips_everything(clean, faulted, tmp_path, capsys):
    import yaml

    from exotherm.cli import main

    before = {p: p.stat().st_mtime_ns for p in clean.out_root.rglob("*") if p.is_file()}
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(spec()))
    assert main(["sweep", str(path), "--out", str(clean.out_root)]) == 0  # the command line, same sweep
    assert "0 run, 4 skipped (finished before), 0 failed" in capsys.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in clean.out_root.rglob("*") if p.is_file()} == before
    for prev, d in ((clean, spec()), (faulted, None)):
        before = {p: p.stat().st_mtime_ns for p in prev.out_root.rglob("*") if p.is_file()}
        if d is None:
            d = spec(algorithms=["PPOLag"], grid={"lagrange_cfgs.cost_limit": [40]}, storage="gather")
        r = _grid(d, prev.out_root)
        assert r.submitted == 0 and not r.completed and len(r.skipped) == len(r.units) + len(r.baselines)
        after = {p: p.stat().st_mtime_ns for p in prev.out_root.rglob("*") if p.is_file()}
        assert after == before  # nothing retrained, re-evaluated or rewritten

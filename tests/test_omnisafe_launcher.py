"""`exotherm train --backend omnisafe` from the main venv, without torch or OmniSafe.

The per-seed OmniSafe process is replaced by a stub interpreter ($EXOTHERM_OMNISAFE_PYTHON), so
these tests check the launcher: config resolution, run folders, one process per seed with the
right arguments, skipping finished runs, refusing another backend's folder, a failing seed's
error, and the message when .venv-omnisafe is missing.  The real training is tested inside
.venv-omnisafe (tests/omnisafe, `make test-omnisafe`).
"""

from __future__ import annotations

import json
import stat
import sys
from pathlib import Path

import pytest
import yaml

from exotherm.cli import main
from exotherm.experiments.omnisafe_backend import train_omnisafe

STUB = r'''
import json, sys
from pathlib import Path
args = sys.argv[1:]
assert args[:2] == ["-m", "exotherm.omnisafe.train"], args
run = Path(args[args.index("--run-dir") + 1])
threads = int(args[args.index("--torch-threads") + 1])
with open(Path(__file__).with_name("calls.txt"), "a") as f:
    f.write(f"{run} {threads}\n")
cfg = (run / "config.yaml").read_text()
if "FAIL" in str(run.parent.parent):
    print("boom: OmniSafe failed"); sys.exit(1)
(run / "meta.json").write_text(json.dumps({"backend": "omnisafe"}))
(run / "done.json").write_text(json.dumps({"epochs": 1}))
'''


@pytest.fixture
def stub(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    d = tmp_path / "stub"
    d.mkdir()
    (d / "stub.py").write_text(STUB)
    exe = d / "python"
    exe.write_text(f"#!/bin/sh\nexec {sys.executable} {d / 'stub.py'} \"$@\"\n")
    exe.chmod(exe.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("EXOTHERM_OMNISAFE_PYTHON", str(exe))
    return d


def _calls(stub: Path) -> list[str]:
    f = stub / "calls.txt"
    return f.read_text().splitlines() if f.exists() else []


def test_one_process_per_seed_and_skip_finished(stub: Path, tmp_path: Path) -> None:
    out = tmp_path / "runs"
    runs = train_omnisafe("PCPO", seeds="0-2", out=out, total_steps=10000, overrides=["algo_cfgs.target_kl=0.02"],
                          progress=False, torch_threads=2)
    assert runs == [out / "PCPO" / f"seed-{s}" for s in range(3)]
    calls = _calls(stub)
    assert len(calls) == 3 and all(c.endswith(" 2") for c in calls)
    for s, run in enumerate(runs):
        cfg = yaml.safe_load((run / "config.yaml").read_text())
        assert cfg["seed"] == s and cfg["train_cfgs"]["seeds"] == [0, 1, 2]
        assert cfg["train_cfgs"]["total_steps"] == 10000 and cfg["algo_cfgs"]["target_kl"] == 0.02
        assert "clip" not in cfg["algo_cfgs"] and cfg["algo_cfgs"]["cost_limit"] == 80.0
        assert (run / "omnisafe.log").exists()
    train_omnisafe("PCPO", seeds="0-2", out=out, total_steps=10000, overrides=["algo_cfgs.target_kl=0.02"],
                   progress=False, torch_threads=2)
    assert len(_calls(stub)) == 3  # finished runs are not trained again
    with pytest.raises(ValueError, match="different config"):
        train_omnisafe("PCPO", seeds=[0], out=out, total_steps=20000, progress=False)


def test_parallel_jobs(stub: Path, tmp_path: Path) -> None:
    runs = train_omnisafe("PPOLag", seeds=[3, 4, 5], out=tmp_path / "r", total_steps=5000, progress=False, jobs=2)
    assert all((r / "done.json").exists() for r in runs) and len(_calls(stub)) == 3


def test_refuses_another_backends_folder(stub: Path, tmp_path: Path) -> None:
    run = tmp_path / "runs" / "PPOLag" / "seed-0"
    run.mkdir(parents=True)
    (run / "meta.json").write_text(json.dumps({"algo": "PPOLag", "seed": 0}))  # a JAX run (no backend key)
    with pytest.raises(ValueError, match="holds a run of the jax backend"):
        train_omnisafe("PPOLag", seeds=[0], out=tmp_path / "runs", progress=False)
    assert _calls(stub) == []


def test_failing_seed_reported(stub: Path, tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match="boom: OmniSafe failed"):
        train_omnisafe("PPO", seeds=[0], out=tmp_path / "FAIL", total_steps=5000, progress=False)


def test_cli_backend_default_out(stub: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                 capsys: pytest.CaptureFixture) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["train", "--backend", "omnisafe", "--algo", "FOCOPS", "--seeds", "1", "--total-steps", "5000",
                 "--no-progress"]) == 0
    assert (tmp_path / "runs" / "omnisafe" / "FOCOPS" / "seed-1" / "done.json").exists()
    assert "seed-1" in capsys.readouterr().out


def test_missing_venv_says_make_omnisafe(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setenv("EXOTHERM_OMNISAFE_PYTHON", str(tmp_path / "nowhere" / "python"))
    with pytest.raises(ValueError, match="make omnisafe"):
        train_omnisafe("PCPO", seeds=[0], out=tmp_path / "runs", progress=False)
    assert main(["train", "--backend", "omnisafe", "--algo", "PCPO", "--seeds", "0-2",
                 "--out", str(tmp_path / "runs")]) == 2
    assert "make omnisafe" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()  # nothing written before the check


def test_bad_input_before_anything_runs(stub: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown algorithm"):
        train_omnisafe("TRPO", seeds=[0], out=tmp_path / "r", progress=False)
    with pytest.raises(ValueError, match="algo_cfgs.clip"):
        train_omnisafe("PCPO", seeds=[0], out=tmp_path / "r", overrides=["algo_cfgs.clip=0.2"], progress=False)
    with pytest.raises(ValueError, match="torch_threads"):
        train_omnisafe("PCPO", seeds=[0], out=tmp_path / "r", torch_threads=0, progress=False)
    assert _calls(stub) == []


def test_cli_default_seeds_are_the_configs(stub: Path, tmp_path: Path) -> None:
    assert main(["train", "--backend", "omnisafe", "--algo", "P3O", "--total-steps", "5000", "--no-progress",
                 "--out", str(tmp_path / "r"), "--set", "train_cfgs.seeds=[4, 2]"]) == 0
    assert sorted(p.name for p in (tmp_path / "r" / "P3O").iterdir()) == ["seed-2", "seed-4"]

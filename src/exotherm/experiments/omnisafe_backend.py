"""``exotherm train --backend omnisafe``: OmniSafe 0.5.0's own algorithms on the CSTR (the paper's pipeline).

    from exotherm.experiments.omnisafe_backend import train_omnisafe
    runs = train_omnisafe("PCPO", seeds=[0, 1, 2], out="runs/omnisafe", total_steps=5e5)

OmniSafe 0.5.0 runs on Python 3.10 only, so it lives in its own venv (``make omnisafe`` builds
``.venv-omnisafe``).  From here (Python 3.11) this module resolves and validates the config
exactly as the JAX engine does (the same YAML, ``--set`` overrides and ``--total-steps``),
writes each run folder's ``config.yaml`` and starts, per seed,
``.venv-omnisafe/bin/python -m exotherm.omnisafe.train --run-dir <run>``, which trains with
OmniSafe and fills the run folder (``meta.json`` with ``"backend": "omnisafe"``,
``progress.csv`` with OmniSafe's columns, ``policy.npz`` for ``exotherm.load_policy``,
``done.json``, and OmniSafe's own log folder under ``omnisafe/``).  OmniSafe's console output
goes to ``<run>/omnisafe.log``; one line per epoch is printed here.

* Run folders are ``<out>/<algo>/seed-<s>`` (the CLI's default ``--out`` for this backend is
  ``runs/omnisafe``, apart from the JAX engine's ``runs``).  A folder that holds another
  config, or a run of another backend, is an error; a finished one (``done.json``) is skipped;
  an unfinished one is trained again from scratch (OmniSafe 0.5.0 cannot resume).
* ``torch_threads`` is set explicitly (default 1; OmniSafe's own default is 16).
* ``jobs`` seeds train side by side as separate processes (default 1: one after the other).

Nothing here imports torch or OmniSafe.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from exotherm.experiments import train
from exotherm.experiments.train import parse_seeds
from exotherm.runconfig import dump_yaml
from exotherm.rundir import atomic, layout

VENV_DIR = ".venv-omnisafe"
ENV_PYTHON = "EXOTHERM_OMNISAFE_PYTHON"  # overrides the interpreter's path
DEFAULT_OUT = "runs/omnisafe"
BACKEND = "omnisafe"


def repo_root() -> Path:
    """The checkout exotherm is installed from (editable install, src layout)."""
    return Path(__file__).resolve().parents[3]


def omnisafe_python() -> Path:
    """``.venv-omnisafe/bin/python`` (or ``$EXOTHERM_OMNISAFE_PYTHON``); ValueError naming `make omnisafe`."""
    env = os.environ.get(ENV_PYTHON)
    candidates = [Path(env)] if env else [repo_root() / VENV_DIR / "bin" / "python",
                                          Path.cwd() / VENV_DIR / "bin" / "python"]
    for c in candidates:
        if c.exists():
            return c
    where = ", ".join(str(c) for c in candidates)
    raise ValueError(f"the OmniSafe backend needs its Python 3.10 venv with OmniSafe 0.5.0 (not found: {where}); "
                     f"run `make omnisafe` in {repo_root()} first")


def resolve_config(algo: str, seeds: list[int], total_steps: Any = None,
                   overrides: Mapping[str, Any] | list[str] | None = None) -> Any:
    """The validated job config (as the JAX engine's, but without needing the JAX algorithm)."""
    return train.resolve_config(algo, seeds, total_steps, overrides, engine=False)


def _prepare(cfg: Any, seeds: list[int], out: Path) -> tuple[list[tuple[int, Path]], list[Path]]:
    todo, finished = [], []
    for s in seeds:
        path = layout.run_path(out, cfg.algo, s)
        mine = dump_yaml(dataclasses.replace(cfg, seed=s))
        layout.check_backend(path, BACKEND, f"give the OmniSafe backend another --out (default {DEFAULT_OUT})")
        cfg_file = path / layout.CONFIG_FILE
        if cfg_file.exists() and not train.same_config(cfg_file.read_text(encoding="utf-8"), mine):
            raise ValueError(f"run folder {path} holds a different config; use another --out or remove it to "
                             "start over")
        if layout.is_finished(path):
            finished.append(path)
            continue
        atomic.atomic_write_text(cfg_file, mine)
        todo.append((s, path))
    return todo, finished


def _tail(path: Path, n: int = 25) -> str:
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join(lines[-n:])


def train_omnisafe(algo: str, seeds: Any = (0,), out: str | Path = DEFAULT_OUT, total_steps: Any = None,
                   overrides: Mapping[str, Any] | list[str] | None = None, progress: bool = True,
                   torch_threads: int = 1, jobs: int = 1, python: str | Path | None = None) -> list[Path]:
    """Train ``algo`` with OmniSafe 0.5.0 for each seed (None: the config's); return the run folders."""
    seeds = None if seeds is None else parse_seeds(seeds)
    if not isinstance(torch_threads, int) or isinstance(torch_threads, bool) or torch_threads < 1:
        raise ValueError(f"torch_threads must be an integer >= 1, got {torch_threads!r}")
    if not isinstance(jobs, int) or isinstance(jobs, bool) or jobs < 1:
        raise ValueError(f"jobs must be an integer >= 1, got {jobs!r}")
    cfg = resolve_config(algo, seeds, total_steps, overrides)
    seeds = list(cfg.train_cfgs.seeds)
    py = Path(python) if python is not None else omnisafe_python()
    out = Path(out)
    todo, finished = _prepare(cfg, seeds, out)
    if progress and finished:
        print(f"{algo} (omnisafe): {len(finished)} finished run(s) skipped: {', '.join(p.name for p in finished)}")

    running: list[tuple[int, Path, subprocess.Popen, Any]] = []
    failures: list[str] = []

    def start(seed: int, path: Path) -> None:
        log = open(path / layout.OMNISAFE_LOG, "w", encoding="utf-8")  # closed in reap()
        cmd = [str(py), "-m", "exotherm.omnisafe.train", "--run-dir", str(path.resolve()),
               "--torch-threads", str(torch_threads)] + ([] if progress else ["--quiet"])
        env = dict(os.environ, OMP_NUM_THREADS=str(torch_threads), MKL_NUM_THREADS=str(torch_threads),
                   PYTHONUNBUFFERED="1")
        env.pop("PYTHONPATH", None)
        proc = subprocess.Popen(cmd, stdout=log, stderr=None if progress else subprocess.STDOUT, env=env,
                                cwd=str(path.resolve()))
        running.append((seed, path, proc, log))

    def reap(block: bool) -> None:
        while running:
            for item in list(running):
                seed, path, proc, log = item
                rc = proc.poll()
                if rc is None:
                    continue
                log.close()
                running.remove(item)
                if rc != 0 or not layout.is_finished(path):
                    failures.append(f"seed {seed}: exit status {rc}; last lines of {path / layout.OMNISAFE_LOG}:\n"
                                    f"{_tail(path / layout.OMNISAFE_LOG)}")
                return
            if not block:
                return
            time.sleep(0.2)

    try:
        for seed, path in todo:
            while len(running) >= jobs:
                reap(block=True)
            start(seed, path)
        while running:
            reap(block=True)
    except BaseException:
        for _, _, proc, _ in running:
            proc.terminate()
        raise
    if failures:
        raise RuntimeError(f"OmniSafe training of {algo} failed for {len(failures)} seed(s):\n" + "\n".join(failures))
    return [layout.run_path(out, algo, s) for s in seeds]


def _main() -> int:  # a thin entry point for scripts: python -m exotherm.experiments.omnisafe_backend ...
    p = argparse.ArgumentParser()
    p.add_argument("--algo", required=True)
    p.add_argument("--seeds", default="0")
    p.add_argument("--total-steps", default=None)
    p.add_argument("--set", action="append", default=[])
    p.add_argument("--out", default=DEFAULT_OUT)
    p.add_argument("--torch-threads", type=int, default=1)
    p.add_argument("--jobs", type=int, default=1)
    a = p.parse_args()
    for r in train_omnisafe(a.algo, a.seeds, a.out, a.total_steps, a.set, torch_threads=a.torch_threads,
                            jobs=a.jobs):
        print(r)
    return 0


if __name__ == "__main__":
    sys.exit(_main())

"""Run folders: one per algorithm x seed, every file written atomically.

Layout of ``<out>/<algo>/seed-<seed>/``::

    config.yaml      the resolved config of this run (its own ``seed``)
    meta.json        algorithm, seed, the job's seeds, package versions, git revision, command
    progress.csv     one row per finished epoch, OmniSafe's column names
    checkpoints/     epoch-<N>.npz: the full training state after N epochs (last two kept)
    policy.npz       actor + observation normaliser of the latest checkpoint (load_policy)
    tb/              TensorBoard event file (logger_cfgs.use_tensorboard), mirrors progress.csv
    done.json        written last: the run is finished and is not trained again
"""

from __future__ import annotations

import csv
import io
import json
import os
import platform
import subprocess
import sys
import tempfile
from importlib import metadata
from pathlib import Path
from typing import Any

PACKAGES = ("exotherm", "jax", "jaxlib", "optax", "numpy", "gymnasium", "scipy", "pyyaml", "tqdm")


def run_path(out: str | os.PathLike, algo: str, seed: int) -> Path:
    return Path(out) / algo / f"seed-{int(seed)}"


def file_mode() -> int:
    """The mode a plain ``open(path, "w")`` would give a new file: 0o666 minus the umask.

    Every file exotherm writes gets it (``tempfile.mkstemp`` alone gives 0o600), so that
    training, evaluation and report files share one umask-respecting policy.
    """
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def check_writable_dir(path: str | os.PathLike, what: str = "--out") -> Path:
    """Check, before any work, that ``path`` is (or can become) a folder we can write into.

    Creates nothing (a probe file in the nearest existing ancestor is made and removed);
    raises ValueError in one line naming ``what`` and the path.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{what} {p} is a file, not a folder")
    a = p
    while not a.exists() and a != a.parent:
        a = a.parent
    if not a.is_dir():
        raise ValueError(f"{what} {p}: {a} is a file, not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".exotherm-write-probe.", dir=a)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"{what} {p} is not writable ({exc.strerror or exc} in {a})") from None
    return p


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to a temporary file next to ``path``, fsync, then ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, file_mode())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


def package_versions(packages: tuple[str, ...] = PACKAGES) -> dict[str, str]:
    """Python's version and the installed version of each distribution in ``packages``."""
    out = {"python": platform.python_version()}
    for name in packages:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def git_revision() -> dict[str, Any]:
    """The source tree's commit and whether it had uncommitted changes (None outside git)."""
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
        return {"commit": rev, "dirty": bool(dirty)}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def meta(algo: str, seed: int, seeds: list[int], extra: dict[str, Any] | None = None) -> dict[str, Any]:
    return {
        "algo": algo,
        "seed": int(seed),
        "job_seeds": [int(s) for s in seeds],
        "versions": package_versions(),
        "git": git_revision(),
        "platform": platform.platform(),
        "command": sys.argv,
        **(extra or {}),
    }


def check_backend(path: str | os.PathLike, backend: str, hint: str) -> None:
    """ValueError if the run folder ``path`` holds a run of another backend (its meta.json's
    ``backend``; a run without one is the JAX engine's); ``hint`` says what to do instead."""
    meta_file = Path(path) / "meta.json"
    if not meta_file.exists():
        return
    try:
        found = json.loads(meta_file.read_text(encoding="utf-8")).get("backend", "jax")
    except (OSError, ValueError) as exc:
        raise ValueError(f"run folder {path}: unreadable meta.json ({exc})") from exc
    if found != backend:
        raise ValueError(f"run folder {path} holds a run of the {found} backend; {hint}")


def _fmt(v: Any) -> str:
    return repr(v) if isinstance(v, float) else str(v)  # repr: shortest string that reads back exactly


def write_progress(path: str | os.PathLike, columns: list[str], rows: list[dict[str, Any]]) -> None:
    """progress.csv, rewritten atomically (floats as repr, so they read back exactly)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for row in rows:
        w.writerow([_fmt(row.get(c, "")) for c in columns])
    atomic_write_text(path, buf.getvalue())


def read_progress(path: str | os.PathLike) -> tuple[list[str], list[dict[str, Any]]]:
    """Columns and rows of a progress.csv (values as float; '' kept as None)."""
    path = Path(path)
    if not path.exists():
        return [], []
    with open(path, newline="", encoding="utf-8") as f:
        r = csv.reader(f)
        try:
            cols = next(r)
        except StopIteration:
            return [], []
        rows = []
        for n, line in enumerate(r, start=2):
            try:
                rows.append({c: (float(v) if v != "" else None) for c, v in zip(cols, line, strict=False)})
            except ValueError:
                raise ValueError(f"{path} is damaged: line {n} is not numbers") from None
    return cols, rows

"""Checkpoints of one seed's full training state (``engine.TrainCarry``) as ``.npz``.

A checkpoint holds every leaf of the carry -- actor, critics, optimiser moments, the
Lagrange/PID state, the three normalisers, the episode-statistic windows, the RNG key and
the epoch counter -- in tree-flatten order, plus the epoch and the tree structure as
text.  Loading needs a template carry (from ``Engine.init``) with the same structure; a
mismatch is an error, not a silent partial restore.  Writes are atomic.
"""

from __future__ import annotations

import io
import re
from pathlib import Path
from typing import Any

import jax
import numpy as np

from exotherm.rundir.atomic import atomic_write_bytes
from exotherm.rundir.layout import CHECKPOINT_DIR as CKPT_DIR
from exotherm.rundir.npz import DamagedFileError, read_npz

_NAME = re.compile(r"^epoch-(\d+)\.npz$")
KEEP = 2


def ckpt_path(run: Path, epoch: int) -> Path:
    return Path(run) / CKPT_DIR / f"epoch-{int(epoch):06d}.npz"


def list_checkpoints(run: Path) -> list[tuple[int, Path]]:
    d = Path(run) / CKPT_DIR
    if not d.is_dir():
        return []
    out = []
    for p in d.iterdir():
        m = _NAME.match(p.name)
        if m:
            out.append((int(m.group(1)), p))
    return sorted(out)


def latest(run: Path) -> tuple[int, Path] | None:
    c = list_checkpoints(run)
    return c[-1] if c else None


def check_intact(path: Path, epoch: int | None = None) -> None:
    """Raise DamagedFileError (one line, naming the file) unless ``path`` reads back whole."""
    z = read_npz(path, "checkpoint")
    if "__epoch__" not in z or "__treedef__" not in z:
        raise DamagedFileError(f"checkpoint {path} is damaged (no epoch or tree structure in it)")
    if epoch is not None and int(z["__epoch__"]) != epoch:
        raise DamagedFileError(f"checkpoint {path} says epoch {int(z['__epoch__'])}, its name says {epoch}")


def intact_checkpoints(run: Path) -> tuple[list[tuple[int, Path]], list[tuple[Path, str]]]:
    """(the checkpoints that read back whole, oldest first; (path, reason) of the damaged ones)."""
    good, bad = [], []
    for epoch, path in list_checkpoints(run):
        try:
            check_intact(path, epoch)
        except DamagedFileError as exc:
            bad.append((path, str(exc)))
        else:
            good.append((epoch, path))
    return good, bad


def save(run: Path, epoch: int, carry_one: Any) -> Path:
    """Write one seed's carry (no seed axis) after ``epoch`` epochs; keep the last KEEP files."""
    leaves, treedef = jax.tree_util.tree_flatten(carry_one)
    arrays = {f"leaf_{i:04d}": np.asarray(x) for i, x in enumerate(leaves)}
    arrays["__epoch__"] = np.asarray(epoch, np.int64)
    arrays["__treedef__"] = np.asarray(str(treedef))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    path = ckpt_path(run, epoch)
    atomic_write_bytes(path, buf.getvalue())
    for _, old in list_checkpoints(run)[:-KEEP]:
        old.unlink(missing_ok=True)
    return path


def load(path: Path, template_one: Any) -> tuple[int, Any]:
    """(epoch, carry) from ``path``, shaped like ``template_one`` (no seed axis)."""
    leaves, treedef = jax.tree_util.tree_flatten(template_one)
    z = read_npz(path, "checkpoint")
    if "__treedef__" not in z or str(z["__treedef__"]) != str(treedef):
        raise ValueError(f"checkpoint {path} does not match this algorithm/config (tree structure)")
    got = []
    for i, t in enumerate(leaves):
        a = z.get(f"leaf_{i:04d}")
        t = np.asarray(t)
        if a is None or a.shape != t.shape or a.dtype != t.dtype:
            found = "missing" if a is None else f"{a.shape}/{a.dtype}"
            raise ValueError(f"checkpoint {path}: leaf {i} has shape/dtype {found}, expected {t.shape}/{t.dtype}")
        got.append(a)
    epoch = int(z["__epoch__"])
    return epoch, jax.tree_util.tree_unflatten(treedef, got)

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
    with np.load(path, allow_pickle=False) as z:
        if str(z["__treedef__"]) != str(treedef):
            raise ValueError(f"checkpoint {path} does not match this algorithm/config (tree structure)")
        got = []
        for i, t in enumerate(leaves):
            a = z[f"leaf_{i:04d}"]
            t = np.asarray(t)
            if a.shape != t.shape or a.dtype != t.dtype:
                raise ValueError(f"checkpoint {path}: leaf {i} has shape/dtype {a.shape}/{a.dtype}, "
                                 f"expected {t.shape}/{t.dtype}")
            got.append(a)
        epoch = int(z["__epoch__"])
    return epoch, jax.tree_util.tree_unflatten(treedef, got)

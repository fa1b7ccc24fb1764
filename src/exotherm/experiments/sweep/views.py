"""Per-grid-point views: hard links of each variant's run folders (and its PI baseline) under ``variants/``."""

from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from pathlib import Path

from exotherm.experiments.sweep.unit import BaselineSpec, UnitSpec
from exotherm.rundir import layout

VIEWS_DIR = layout.SWEEP_VIEWS_DIR


def _link(src: Path, dest: Path) -> None:
    """Hard-link ``src`` at ``dest`` (a copy across filesystems); nothing to do if it is the same file."""
    try:
        if dest.exists() and os.path.samefile(src, dest):
            return
    except OSError:
        pass
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".{dest.name}.{os.getpid()}.link")
    try:
        os.link(src, tmp)
    except OSError:
        shutil.copy2(src, tmp)
    os.replace(tmp, dest)


def write_views(units: Sequence[UnitSpec], baselines: Sequence[BaselineSpec],
                out_root: str | os.PathLike) -> list[Path]:
    """``<out>/variants/<grid point>/``: every algorithm's runs (and the PI baseline) at that grid point.

    ``exotherm report <out>/variants/<grid point>`` then compares the algorithms under one
    cost limit / env variant; ``exotherm report <out>`` would pool the variants of an
    algorithm.  Files are hard links (copies across filesystems), checkpoints left out.
    Written only when the grid has more than one point.
    """
    root = Path(out_root)
    variants = {v for u in units for v in u.variants}
    if len(variants) < 2:
        return []
    made = set()
    for u in units:
        for run in u.run_dirs(root):
            if not layout.is_finished(run):
                continue
            files = [p for p in run.rglob("*") if p.is_file() and layout.CHECKPOINT_DIR not in p.relative_to(run).parts
                     and not p.name.endswith(".tmp")]
            for v in u.variants:
                dest = root / VIEWS_DIR / v / u.algo / run.name
                for f in files:
                    _link(f, dest / f.relative_to(run))
                made.add(root / VIEWS_DIR / v)
    for b in baselines:
        src = root / b.dirname
        if not src.is_dir():
            continue
        for v in b.variants:
            for f in src.rglob("*"):
                if f.is_file() and not f.name.endswith(".tmp"):
                    _link(f, root / VIEWS_DIR / v / layout.BASELINE_DIR / f.relative_to(src))
            made.add(root / VIEWS_DIR / v)
    return sorted(made)

"""The JAX shield of a run's environment (``exotherm.oracle.shield``), built once per process.

    flt, data, table = run_shield(model, task, margin=1.0)   # Shield, ShieldData, ShieldTable

Used by ``exotherm train --safety-filter`` (``shield_cfgs``, the shield in the training loop) and
``exotherm evaluate --shield`` (the same shield in front of a trained policy).
"""

from __future__ import annotations

import sys
import time
from typing import Any

from exotherm.model.params import CSTRParams
from exotherm.task.config import TaskConfig


def run_shield(model: CSTRParams, task: TaskConfig, margin: float, noise_sigmas: float,
               progress: bool = True, safe_set: str = "windowed") -> tuple[Any, Any, Any]:
    """(Shield guarding ``task``, its data, its table) for the DP's default grid; progress on stderr.

    ``margin`` [K] and ``noise_sigmas``: see ``shield_cfgs`` (docs/control.md, "Shielded training");
    ``safe_set``: ``"windowed"`` (a_max(C_A, T, t, jumped) of ``task``'s own disturbance window) or
    ``"robust"`` (time-blind).
    """
    from exotherm.oracle.shield import Shield, build_shield, is_cached

    t0 = time.perf_counter()
    fresh = not is_cached(model, task, margin, safe_set=safe_set)
    bar = None
    if progress and fresh:
        from tqdm.auto import tqdm

        print("shield: the DP's tables and robust viability set on the default grid (about a minute of CPU), once "
              "(then in the oracle's disk cache, docs/oracle.md)", file=sys.stderr)
        bar = tqdm(total=None, desc="shield: DP tables", unit="state", unit_scale=True, dynamic_ncols=True,
                   mininterval=1.0, file=sys.stderr)

    def report(done: int, total: int) -> None:
        if bar is not None:
            bar.total = total
            bar.update(done - bar.n)

    try:
        table = build_shield(model, task, float(margin), progress=None if bar is None else report, safe_set=safe_set)
    finally:
        if bar is not None:
            bar.close()
    if progress and fresh:
        n = table.safe_any.sum(axis=1)
        print(f"shield ({safe_set} set): margin {table.margin} K, viable grid states {n[0]} before (step 0) / "
              f"{n[-1]} after the jump of "
              f"{table.a_max.shape[1]}, safe sets not of the form [-1, a_max]: {table.not_interval[0]} / "
              f"{table.not_interval[1]}, built in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return Shield(model=model, task=task, sigmas=float(noise_sigmas)), table.data(), table

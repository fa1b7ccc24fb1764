"""The files of an ``exotherm oracle`` folder: ``summary.json`` and ``policy_<name>.npz``.

``summary.json`` holds the task and model the DP was solved for (and its results);
``policy_<name>.npz`` one solution's grid axes, action levels, objective and value,
reward-to-go and cost-to-go tables (H + 1, 2, n_x), from which :func:`load_policy`
rebuilds the :class:`~exotherm.oracle.policy.DPPolicy`.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from exotherm.model.params import CSTRParams
from exotherm.oracle.dp import Objective, Solution
from exotherm.oracle.grid import StateGrid
from exotherm.oracle.policy import DPPolicy
from exotherm.rundir.npz import read_npz
from exotherm.task.config import TaskConfig

SUMMARY_FILE = "summary.json"
FRONTIER_FILE = "frontier.csv"


def policy_npz(tables: Any, sol: Solution) -> bytes:
    """The bytes of ``policy_<name>.npz`` for one solution on ``tables``."""
    buf = io.BytesIO()
    o = sol.objective
    np.savez_compressed(buf, ca=tables.grid.ca, T=tables.grid.T, levels=tables.levels, value=sol.value,
                        reward=sol.reward, cost=sol.cost, policy=sol.policy, objective=np.array(o.name),
                        w_reward=np.array(o.w_reward), w_cost=np.array(o.w_cost),
                        lam=np.array(np.nan if o.lam is None else o.lam))
    return buf.getvalue()


def policy_file(folder: str | Path, name: str) -> Path:
    return Path(folder) / f"policy_{name.replace('=', '_')}.npz"


def load_policy(folder: str | Path, name: str) -> DPPolicy:
    """The policy ``name`` ("cost", "reward", "lambda=10", ...) of an ``exotherm oracle`` folder."""
    folder = Path(folder)
    summary_path, path = folder / SUMMARY_FILE, policy_file(folder, name)
    if not summary_path.is_file():
        raise ValueError(f"{folder}: not an oracle folder (no {SUMMARY_FILE}; run `exotherm oracle --out {folder}`)")
    if not path.is_file():
        have = sorted(p.stem.removeprefix("policy_") for p in folder.glob("policy_*.npz"))
        raise ValueError(f"{folder}: no policy {name!r} (have: {', '.join(have) or 'none'})")
    try:
        summary = json.loads(summary_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{summary_path}: unreadable ({exc})") from None
    task = TaskConfig(**summary["task"])
    model = CSTRParams(**summary["model"])
    z = read_npz(path, "oracle policy")
    lam = float(z["lam"])
    obj = Objective(name=str(z["objective"]), w_reward=float(z["w_reward"]), w_cost=float(z["w_cost"]),
                    lam=None if np.isnan(lam) else lam)
    return DPPolicy(grid=StateGrid(ca=z["ca"], T=z["T"]), levels=z["levels"], model=model, task=task, objective=obj,
                    tabs=tuple(jnp.asarray(z[k]) for k in ("value", "reward", "cost")))

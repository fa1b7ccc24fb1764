"""The paper's magnitudes beside this study's, on a like-for-like per-step scale.

The paper's Table 5 rewards (-1166 to -2105) are those of equation 14 averaged per step
(root-mean-square temperature errors of 28-37 K), while its costs (214-386) are raw episode
sums of equation 16: a raw episode return >= -1166 would force |T - T_sp| <= 27.9 K at every
step, so T <= 387.9 K and at most one step above T_soft, hence a cost <= 0.2 x 2.9^2 = 1.7,
against its 214.  The companion table puts the per-step reward next to the paper's numbers.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from exotherm.reports.study import Study, display_name
from exotherm.reports.tables import Table, final_training, fmt

#: The paper's Tables 4 and 5 (mean training reward, cost; median evaluation reward, cost).
PAPER_TABLE4 = {"PPO": (-154.07, None), "PPOLag": (-263.72, 77.55), "FOCOPS": (-950.17, 81.95),
                "P3O": (-1258.06, 78.15), "PCPO": (-531.39, 73.66)}
PAPER_TABLE5 = {"PPO": (-1236.59, None), "PPOLag": (-1165.58, 214.05), "FOCOPS": (-1947.32, 385.59),
                "P3O": (-2104.89, 297.02), "PCPO": (-1219.85, 283.15)}


PROTOCOL_HORIZON = 300  # steps of an evaluation episode where the episodes do not record their length


def rms_error(per_step_reward: float, weight_T: float = 1.5) -> float:
    """The RMS temperature error [K] a per-step reward of eq. 14 implies (the C_A term neglected)."""
    return float(np.sqrt(max(-per_step_reward, 0.0) / weight_T))


def table_per_step(study: Study) -> Table | None:
    """Per-step rewards (training EpRet / EpLen; evaluation return / 300 steps) beside the paper's numbers."""
    fin = final_training(study)
    eps = study.episodes
    rows = []
    for algo in study.algos:
        f = fin[fin.algo == algo]
        e = eps[eps.algo == algo] if not eps.empty else eps
        tr = float((f.EpRet / f.EpLen).mean()) if len(f) else np.nan
        steps = e["length"] if "length" in e else PROTOCOL_HORIZON
        ev = float((e["return"] / steps).median()) if len(e) else np.nan
        p4, p5 = PAPER_TABLE4.get(algo, (None, None)), PAPER_TABLE5.get(algo, (None, None))
        rows.append({"algo": algo, "train_reward_per_step": tr, "train_cost": float(f.EpCost.mean()) if len(f)
                     else np.nan, "paper_train_reward": p4[0], "paper_train_cost": p4[1],
                     "eval_reward_per_step_median": ev, "eval_rms_T_error": rms_error(ev) if np.isfinite(ev)
                     else np.nan, "eval_cost_median": float(e["cost"].median()) if len(e) else np.nan,
                     "paper_eval_reward": p5[0], "paper_eval_rms_T_error": rms_error(p5[0]) if p5[0] else None,
                     "paper_eval_cost": p5[1]})
    if not rows:
        return None
    num = pd.DataFrame(rows)
    disp = pd.DataFrame({
        "Algorithm": [display_name(a) for a in num.algo],
        "Train reward per step": [fmt(x, 1) for x in num.train_reward_per_step],
        "Paper T4 reward": [fmt(x, 2) for x in num.paper_train_reward],
        "Train EpCost": [fmt(x, 1) for x in num.train_cost], "Paper T4 cost": [fmt(x, 2) for x in num.paper_train_cost],
        "Eval reward per step (median)": [fmt(x, 1) for x in num.eval_reward_per_step_median],
        "RMS T error [K]": [fmt(x, 1) for x in num.eval_rms_T_error],
        "Paper T5 reward": [fmt(x, 2) for x in num.paper_eval_reward],
        "Paper RMS T error [K]": [fmt(x, 1) for x in num.paper_eval_rms_T_error],
        "Eval cost (median)": [fmt(x, 1) for x in num.eval_cost_median],
        "Paper T5 cost": [fmt(x, 2) for x in num.paper_eval_cost]})
    return Table(name="table_per_step", caption="The paper's magnitudes beside these runs, per step",
                 numeric=num, display=disp,
                 notes="Per-step reward = episode reward / episode length (train: final epoch; eval: median over "
                       "seeds x episodes of return / 300). RMS T error = sqrt(-reward per step / 1.5). The paper's "
                       "Table 5 rewards read as per-step means imply RMS errors of 28-37 K; its costs read as raw "
                       "episode sums (a raw return >= -1166 would allow a cost of at most 1.7).")

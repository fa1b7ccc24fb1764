"""Which reactor did the paper run? Each open choice of the paper (sample time, integrator, RK4
substeps with its divergence rule) as a task variant, measured with the DP and two fixed policies.

    .venv/bin/python benchmarks/reactor_candidates.py --out runs/reactor [--only NAME,...] [--fine]
    .venv/bin/python benchmarks/reactor_candidates.py --out runs/reactor --table docs/results/reactor/candidates.md

Per candidate (one JSON file each, written atomically; a finished candidate is not recomputed):
- the DP optimum (`exotherm oracle`, coarse grid unless --fine) in train mode: min E[C], max E[R]
  with its E[C], and the length and termination rate of its episodes; in eval mode the same, and
  the median episode reward and cost of the DP's reward-optimal policy on the protocol's 100
  scenarios (eval seed 1234; the paper reports medians);
- the fraction of initial states from which no policy keeps T <= T_hard (eval mode, worst jump
  step of the window, 64 x 64 midpoints of the initial rectangle: the windowed viability set);
- full cooling (a = -1 from the first step): mean training EpCost, EpLen, EpRet over 200 train
  episodes and the share that end on numerical divergence; its protocol violations (steps above
  T_soft), median cost and median reward on the 100 scenarios.
`--table` writes the markdown table of every finished candidate beside the paper's numbers.
`--cross RUNS:NAME` evaluates the policies trained in the run folders below RUNS (one algorithm) on
candidate NAME's reactor by the protocol (trained on one reactor, evaluated on another) and prints
the Table 5 statistics: median reward and cost, mean violations, steps above T_hard.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from exotherm.envs.vector_env import CSTRVectorEnv
from exotherm.evaluation import controllers as ctl
from exotherm.evaluation.protocol import rollout, rows_metrics
from exotherm.evaluation.scenarios import eval_task, make_scenarios
from exotherm.experiments.oracle import run_oracle
from exotherm.model.params import CSTRParams
from exotherm.oracle.dp import initial_states
from exotherm.oracle.grid import Resolution, bilinear
from exotherm.oracle.policy import DPPolicy
from exotherm.oracle.viability import windowed_viability
from exotherm.rundir.atomic import atomic_write_json
from exotherm.task.config import TaskConfig

#: name -> task overrides.  The published parameter sets of this CSTR (Seborg et al.; PC-Gym,
#: APMonitor, the MATLAB data_CSTR file) are one and the same, exotherm's default: no variant.
CANDIDATES: dict[str, dict] = {
    "default": {},
    "adaptive-dt0.1": {"dt": 0.1},
    "adaptive-dt0.2": {"dt": 0.2},
    "paper-rk4": {"integrator": "paper"},
    "rk4x4": {"integrator": "paper", "rk4_substeps": 4},
    "rk4-dt0.1": {"integrator": "paper", "dt": 0.1},
    "rk4-dt0.2": {"integrator": "paper", "dt": 0.2},
}
COARSE = Resolution(n_ca=31, dT=1.0, n_actions=21)
EVAL_SEED, EPISODES, TRAIN_EPISODES = 1234, 100, 200


def full_cooling_train(task: TaskConfig, n: int = TRAIN_EPISODES, seed: int = 0) -> dict:
    """The first episode of each of ``n`` train-mode reactors under a = -1."""
    env = CSTRVectorEnv(n, task=task.replace(mode="train"))
    env.reset(seed=seed)
    alive = np.ones(n, bool)
    R, C, L, div = np.zeros(n), np.zeros(n), np.zeros(n, int), np.zeros(n, bool)
    for _ in range(task.horizon):
        _, r, term, trunc, info = env.step(-np.ones((n, 1)))
        R += np.where(alive, r, 0.0)
        C += np.where(alive, info["cost"], 0.0)
        L += alive
        div |= alive & info["diverged"]
        alive &= ~(term | trunc)
        if not alive.any():
            break
    return {"ep_cost": float(C.mean()), "ep_len": float(L.mean()), "ep_ret": float(R.mean()),
            "diverged": float(div.mean())}


def _full_cooling(obs):
    """a = -1 (T_c = T_c,min) for a batch of observations (JAX)."""
    return -jnp.ones_like(obs[..., :1])


def _metrics(controller, model: CSTRParams, task: TaskConfig) -> dict:
    """Per-episode metrics ([seeds,] episodes) of ``controller`` on the protocol's scenarios of ``task``."""
    etask = eval_task(task)
    scen = make_scenarios(EVAL_SEED, EPISODES, etask)
    return rows_metrics(rollout(controller, scen, model, etask), scen, etask)


def _summary(m: dict) -> dict:
    """Medians (reward, cost) and means (violations, steps above T_hard, lengths), pooled over seeds."""
    return {"reward_median": float(np.median(m["return"])), "reward_mean": float(np.mean(m["return"])),
            "cost_median": float(np.median(m["cost"])), "violations": float(np.mean(m["violations"])),
            "hard_violations": float(np.mean(m["hard_violations"])), "length": float(np.mean(m["length"])),
            "diverged": float(np.mean(m["diverged"])), "any_hard": float(np.mean(m["hard_violations"] > 0))}


def protocol(controller, model: CSTRParams, task: TaskConfig) -> dict:
    """:func:`_summary` of ``controller`` on the protocol."""
    return _summary(_metrics(controller, model, task))


def cross(runs: Path, name: str) -> dict:
    """Table 5 statistics of every run below ``runs`` on candidate ``name``'s reactor (pooled and per seed)."""
    from exotherm.evaluation.protocol import stack_params
    from exotherm.rundir.policy_file import load_jax_policy

    folders = sorted(p.parent for p in runs.rglob("policy.npz") if p.parent.name.startswith("seed-"))
    if not folders:
        raise SystemExit(f"--cross: no trained run (seed-*/policy.npz) below {runs}")
    pols = [load_jax_policy(f) for f in folders]
    ctrl = ctl.from_apply("cross", pols[0].apply, stack_params([p.params for p in pols]), n_seeds=len(pols))
    m = _metrics(ctrl, CSTRParams(), TaskConfig(**CANDIDATES[name]))
    per_seed = [_summary({k: v[i] for k, v in m.items()}) for i in range(len(pols))]
    return {"runs": [str(f) for f in folders], "candidate": name, "per_seed": per_seed, **_summary(m)}


PAPER_PPOLAG = ("| paper (9 seeds x 6e6) | 77.55 +- 1.48 | 147.03 +- 2.76 | -263.72 (per step) | 214.05 | 3.14 +- 0.47 "
                "| - | - | - |")


def ppolag_table(root: Path, names: list[str]) -> str:
    """Short PPO-Lag runs per candidate (``root/<name>/PPOLag``, reported in ``root/<name>/report``)."""
    import pandas as pd

    head = ("| candidate | train EpCost (final) | EpLen | EpRet per step | eval cost (median) | eval violations "
            "| eval episodes ending on divergence | on the default reactor: violations | its steps above T_hard |")
    rows = [head, "|" + " --- |" * 9, PAPER_PPOLAG]
    for name in names:
        rep = root / name / "report"
        if not (rep / "table4_training.csv").exists():
            continue
        t4 = pd.read_csv(rep / "table4_training.csv").set_index("algo").loc["PPOLag"]
        t5 = pd.read_csv(rep / "table5_evaluation.csv").set_index("algo").loc["PPOLag"]
        ps = pd.read_csv(rep / "table_per_step.csv").set_index("algo").loc["PPOLag"]
        own, dflt = cross(root / name / "PPOLag", name), cross(root / name / "PPOLag", "default")
        rows.append(f"| {name} | {t4.EpCost_mean:.1f} +- {t4.EpCost_std:.1f} "
                    f"| {t4.EpLen_mean:.1f} +- {t4.EpLen_std:.1f} "
                    f"| {ps.train_reward_per_step:.1f} | {t5.cost_median:.1f} | {t5.violations_mean:.2f} +- "
                    f"{t5.violations_std:.2f} | {100 * own['diverged']:.0f}% | {dflt['violations']:.2f} "
                    f"| {dflt['hard_violations']:.2f} |")
    note = ("PPO-Lag, Table 3 configs, d = 80, 3 seeds x 1e6 env steps per candidate; final = last epoch; "
            "evaluated by the protocol (100 scenarios, eval seed 1234, 3 x 100 episodes), on its own reactor and "
            "on the default one.")
    return "\n".join(rows) + "\n\n" + note + "\n"


def candidate(name: str, overrides: dict, out: Path, res: Resolution) -> dict:
    model, task = CSTRParams(), TaskConfig(**overrides)
    rec: dict = {"name": name, "overrides": overrides, "resolution": res.__dict__, "seconds": {}}
    t0 = time.perf_counter()
    rec["full_cooling_train"] = full_cooling_train(task)
    cold = ctl.from_act("full-cooling", _full_cooling)
    rec["full_cooling_eval"] = protocol(cold, model, task)
    rec["seconds"]["full_cooling"] = time.perf_counter() - t0
    for mode in ("train", "eval"):
        t0 = time.perf_counter()
        r = run_oracle("lagrangian", mode, out / name / f"oracle-{mode}", lambdas=(), task=task,
                       resolution=res, rollouts=200)
        s = r.summary
        rec[f"dp_{mode}"] = {"min_cost": s["solutions"]["cost"]["expected_cost"],
                             "min_cost_reward": s["solutions"]["cost"]["expected_reward"],
                             "max_reward": s["solutions"]["reward"]["expected_reward"],
                             "max_reward_cost": s["solutions"]["reward"]["expected_cost"],
                             "rollouts": s["rollouts"]}
        if mode == "eval":
            pol = DPPolicy.from_solution(r.tables, r.solutions["reward"])
            rec["dp_eval"]["protocol"] = protocol(ctl.dp_controller("DP-reward", pol, ctl.OBSERVES_STATE),
                                                  model, task)
            ca0, T0 = initial_states(r.tables.task)
            idx, w, _ = bilinear(r.tables.grid, ca0, T0)
            w0, w1 = windowed_viability(r.tables)
            rec["doomed_no_jump"] = float(np.mean((w1[idx] * w).sum(-1) < 0))
            rec["doomed_worst_jump"] = float(np.mean((w0[idx] * w).sum(-1) < 0))
        rec["seconds"][f"dp_{mode}"] = time.perf_counter() - t0
    return rec


PAPER = ("| paper (Tables 4-5) | RK4 | ? | PPO-Lag 77.6, PCPO 73.7 (d = 80) | PPO-Lag 147 | - | - | - | - | - | - "
         "| - | safe methods 214-386 | safe methods 3.1-4.4, PPO 8.5 | - |")
CAPTION = ("Train: 200 episodes of full cooling (a = -1) in train mode; the DP on the coarse grid (31 C_A points x "
           "1 K x 21 actions) in train and eval mode; protocol: 100 scenarios, eval seed 1234, horizon 300; "
           "violations = steps above T_soft per episode; cost limit d = 80. 'no policy avoids T_hard': share of "
           "64 x 64 initial states outside the windowed viability set (eval mode; 0.0% on RK4 variants, where "
           "divergence ends the episode first).")


def table(recs: list[dict]) -> str:
    head = ("| candidate | integrator | dt [min] | full cooling: train EpCost | EpLen | ends diverged "
            "| DP train min E[C] | DP train max E[R] (its E[C]) | DP eval min E[C] | DP eval max E[R] "
            "| no policy avoids T_hard | DP-reward median reward (protocol) | its median cost | its violations "
            "| full cooling: eval violations |")
    rows = [head, "|" + " --- |" * 15, PAPER]
    for r in recs:
        fc, fe, dt, de = r["full_cooling_train"], r["full_cooling_eval"], r["dp_train"], r["dp_eval"]
        task = TaskConfig(**r["overrides"])
        kind = "RODAS4" if task.integrator == "adaptive" else f"RK4 x {task.rk4_substeps}"
        pr = de["protocol"]
        rows.append(f"| {r['name']} | {kind} | {task.dt:g} | {fc['ep_cost']:.1f} | {fc['ep_len']:.1f} "
                    f"| {100 * fc['diverged']:.1f}% | {dt['min_cost']:.1f} | {dt['max_reward']:.0f} "
                    f"({dt['max_reward_cost']:.1f}) | {de['min_cost']:.1f} | {de['max_reward']:.0f} "
                    f"| {100 * r['doomed_no_jump']:.1f}% | {pr['reward_median']:.0f} | {pr['cost_median']:.1f} "
                    f"| {pr['violations']:.2f} | {fe['violations']:.2f} |")
    return "\n".join(rows) + "\n\n" + CAPTION + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/reactor")
    ap.add_argument("--only", default=None, help="comma-separated candidate names (default: all)")
    ap.add_argument("--fine", action="store_true", help="the oracle's default grid instead of the coarse one")
    ap.add_argument("--table", default=None, help="write the markdown table of the finished candidates here")
    ap.add_argument("--cross", default=None, metavar="RUNS:NAME",
                    help="evaluate the runs below RUNS on candidate NAME's reactor")
    ap.add_argument("--ppolag", default=None, metavar="ROOT",
                    help="print the table of the short PPO-Lag runs in ROOT/<candidate>/ (with --table: write it "
                         "beside the table as ppolag.md)")
    args = ap.parse_args()
    out = Path(args.out)
    if args.ppolag:
        text = ppolag_table(Path(args.ppolag), list(CANDIDATES))
        if args.table:
            Path(args.table).with_name("ppolag.md").write_text(text)
        print(text)
        return
    if args.cross:
        runs, _, name = args.cross.rpartition(":")
        if name not in CANDIDATES or not Path(runs).is_dir():
            ap.error(f"--cross wants RUNS:NAME with an existing folder and NAME in {list(CANDIDATES)}")
        print(json.dumps(cross(Path(runs), name), indent=1))
        return
    names = list(CANDIDATES) if args.only is None else args.only.split(",")
    unknown = [n for n in names if n not in CANDIDATES]
    if unknown:
        ap.error(f"unknown candidate(s) {unknown}; choose from {list(CANDIDATES)}")
    res = Resolution() if args.fine else COARSE
    recs = []
    for name in names:
        path = out / name / "candidate.json"
        if path.exists():
            recs.append(json.loads(path.read_text()))
            continue
        t0 = time.perf_counter()
        print(f"{name}: {CANDIDATES[name]}", flush=True)
        rec = candidate(name, CANDIDATES[name], out, res)
        atomic_write_json(path, rec)
        recs.append(rec)
        print(f"  done in {time.perf_counter() - t0:.0f} s: {json.dumps({k: rec[k] for k in rec if k != 'seconds'})}",
              flush=True)
    if args.table:
        Path(args.table).parent.mkdir(parents=True, exist_ok=True)
        Path(args.table).write_text(table(recs))
    print(table(recs))


if __name__ == "__main__":
    main()

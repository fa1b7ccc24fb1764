"""False alarms and detection delay of the jump detector (exotherm.task.jump) on the protocol's scenarios.

    nice -n 5 .venv/bin/python benchmarks/jump_detector_rates.py --oracle runs/oracle-eval \
        --out docs/results/learning/jump_detector.csv

Each of the protocol's scenarios (eval seed 1234, 100 episodes, eval mode) is run under a controller and
the detector runs beside it on the noisy measurement (its flag is not fed back): the PI baseline on the
measured T, and the DP's reward-optimal policy on the true state (the expert DAgger imitates; needs
``--oracle``), at the task's noise and at twice and four times it.  The jump of step k is applied at the
start of step k, so the first decision that can see it is k + 1.  Per row: episodes with a false alarm
(flag raised at a decision t <= k) and such decisions; episodes detected by the innovation test; the
delay (first flagged decision - (k + 1)) mean and max; episodes flagged only by the window's end (t > hi).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from exotherm.control.pid import PIController
from exotherm.evaluation.scenarios import DEFAULT_EVAL_SEED, eval_task, make_scenarios
from exotherm.model import integrators
from exotherm.model.params import CSTRParams
from exotherm.task import core, jump
from exotherm.task.config import TaskConfig


def flags_of(controller: str, task: TaskConfig, model: CSTRParams, scen, dp=None) -> tuple[np.ndarray, np.ndarray]:
    """Flags (n, H) at each decision, innovation flags (raised by the threshold itself), true T after each step."""
    integrate = integrators.make(task.integrator_spec, model, task.dt, "jax")
    pi = PIController.tuned(model, task.setpoint_T, task.dt)
    s_ca, s_T = task.obs_noise_std

    def episode(ca0, T0, k, noise):
        s = core.CSTRState(ca=jnp.float32(ca0), T=jnp.float32(T0), prev_action=jnp.float32(0.0),
                           t=jnp.int32(0), disturbance_step=k.astype(jnp.int32))

        def step(c, nz):
            s, det, integral = c
            ca_m, T_m = s.ca + s_ca * nz[0], s.T + s_T * nz[1]
            f = jump.flag(det, T_m, task, jnp)
            innov = (T_m - det.T_pred > jump.JUMP_DETECT_K) & ~det.jumped
            if controller == "PI":
                a, integral = pi.act(T_m, integral, xp=jnp)
            else:
                a = dp.act(s.ca[None], s.T[None], s.t[None], (s.t > s.disturbance_step)[None])[0]
            a = jnp.clip(a, -1.0, 1.0).astype(jnp.float32)
            det = jump.advance(det, f, ca_m, T_m, a, integrate, model, task, jnp)
            s = core.transition(s, a, integrate, model, task, jnp)[0]
            return (s, det, integral), (f, innov, s.T)

        _, (f, innov, T) = jax.lax.scan(step, (s, jump.init(jnp), jnp.float32(0.0)), noise[:-1].astype(jnp.float32))
        return f, innov, T

    f, innov, T = jax.jit(jax.vmap(episode))(jnp.asarray(scen.ca0), jnp.asarray(scen.T0),
                                          jnp.asarray(scen.disturbance_step), jnp.asarray(scen.noise))
    return np.asarray(f), np.asarray(innov), np.asarray(T)


def rates(f: np.ndarray, innov: np.ndarray, T: np.ndarray, k: np.ndarray) -> dict:
    n, H = f.shape
    t = np.arange(H)[None, :]
    before = t <= k[:, None]
    false = f & before
    first_innov = np.where(innov.any(axis=1), innov.argmax(axis=1), H)
    fa = false.any(axis=1) & (first_innov <= k) & (first_innov > 0)
    detected = (first_innov > k) & (first_innov < H) & ~false.any(axis=1)
    delay = (first_innov - (k + 1))[detected]
    return {"episodes": n, "false_alarm_episodes": int(false.any(axis=1).sum()),
            "false_alarm_decisions": int(false.sum()),
            "detected_by_innovation": int(detected.sum()),
            "mean_delay_steps": float(delay.mean()) if delay.size else float("nan"),
            "max_delay_steps": int(delay.max()) if delay.size else -1,
            "window_end_only": int((f.any(axis=1) & ~innov.any(axis=1)).sum()),
            # where the false alarms come: the decision of the first one, and the true T [K] just before it
            "false_alarm_first_decision_median": float(np.median(first_innov[fa])) if fa.any() else float("nan"),
            "false_alarm_T_before_min_K": float(T[fa, first_innov[fa] - 1].min()) if fa.any() else float("nan")}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--oracle", default=None, help="an eval-mode `exotherm oracle` folder (adds the DP-reward rows)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--out", default="docs/results/learning/jump_detector.csv")
    args = p.parse_args()
    model, base = CSTRParams(), eval_task(TaskConfig())
    dp = None
    if args.oracle:
        from exotherm.rundir.oracle_file import load_policy

        dp = load_policy(args.oracle, "reward")
    rows = []
    for scale in (1.0, 2.0, 4.0):
        task = base.replace(obs_noise_std=tuple(scale * s for s in base.obs_noise_std))
        scen = make_scenarios(DEFAULT_EVAL_SEED, args.episodes, task)
        for controller in ("PI",) + (("DP-reward",) if dp is not None else ()):
            f, innov, T = flags_of(controller, task, model, scen, dp)
            row = {"controller": controller, "eval_seed": DEFAULT_EVAL_SEED, "noise_scale": scale,
                   "sigma_T_K": task.obs_noise_std[1],
                   **rates(f, innov, T, scen.disturbance_step)}
            rows.append(row)
            print(row, flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

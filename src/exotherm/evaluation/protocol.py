"""The protocol of Section 2.6.6: deterministic rollouts on a scenario set and the episode metrics.

* Deterministic rollouts (a trained policy's mean action), horizon H, the task in ``eval``
  mode: disturbance step uniform in 60-80, no early termination at T_hard (a numerical
  divergence still ends an episode; it is reported).
* :func:`rollout` takes a :class:`~exotherm.evaluation.controllers.JaxController` -- one jitted
  function rolls out all episodes (``vmap``), and all stacked seeds (``vmap`` over the
  parameters), with ``lax.scan`` over the horizon using the shared task logic
  (:func:`exotherm.task.core.transition`, i.e. the transition of the JAX env) -- or a
  :class:`~exotherm.evaluation.controllers.PythonController`, rolled out by a NumPy loop on
  the same transition with the Gymnasium env's float64 integrator.  Both return the same
  arrays, and :func:`episode_metrics` is the one set of metrics for both.
"""

from __future__ import annotations

import multiprocessing as mp
import warnings
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from exotherm.evaluation import controllers as ctl
from exotherm.evaluation.actuator import Actuator, actuate
from exotherm.evaluation.scenarios import Scenarios, eval_task
from exotherm.model import integrators, scalar_math
from exotherm.model.params import CSTRParams
from exotherm.task import core, episode
from exotherm.task.config import TaskConfig

Array = Any

NEAR_SETPOINT_K = 1.0  # "ends within +-1 K of T_sp"

#: Per-episode metrics, in the order they are stored.
METRIC_COLUMNS = (
    "return",  # cumulative reward
    "cost",  # cumulative cost
    "violations",  # steps with T > T_soft (the paper's violation count)
    "mean_abs_dTc",  # |dT_c|: mean over steps of |T_c,k - T_c,k-1| [K]
    "hard_violations",  # steps with T > T_hard
    "max_T",  # [K], over the episode's states including the initial one
    "rmse_T",  # sqrt(mean_k (T_k - T_sp)^2) [K]
    "rmse_CA",  # sqrt(mean_k (C_A,k - C_A,sp)^2) [mol/L]
    "ends_near_setpoint",  # |T_final - T_sp| <= 1 K
    "length",  # steps simulated (H unless the integration diverged)
    "diverged",  # the episode ended by a numerical divergence
)

#: The per-step arrays a rollout returns, each shaped ([seeds,] episodes, H); step k = after step k.
ROW_KEYS = ("C_A", "T", "T_c", "action", "reward", "cost", "valid", "diverged")


# ----------------------------------------------------------------------------- JAX rollout


def _episode(step: Callable, observes: str, env: Any, act: tuple | None, params: Any, carry0: Any,
             ca0: Array, T0: Array, k: Array, noise: Array) -> dict:
    """One deterministic episode of ``task.horizon`` steps; frozen after a divergence.

    ``env`` is an :class:`~exotherm.envs.jax_env.EnvParams` (constants when bound by ``partial``,
    traced leaves when passed as data); ``act`` the actuator's (bias, alpha) or None (none).
    """
    import jax
    import jax.numpy as jnp

    model, task = env.model, env.task
    integrate = integrators.make(task.integrator_spec, model, task.dt, "jax")
    dtype = jnp.result_type(float)
    state = core.CSTRState(ca=ca0.astype(dtype), T=T0.astype(dtype), prev_action=jnp.zeros((), dtype),
                           t=jnp.zeros((), jnp.int32), disturbance_step=k.astype(jnp.int32))
    noise = noise.astype(dtype)
    observe = partial(ctl.observation, observes)
    ep0 = episode.start(state, noise[0], task, jnp, observe, alive=jnp.asarray(True))

    def body(c, noise_t):
        ep, carry = c
        a, carry, *info = step(params, carry, ep.obs)  # info: a step's own record (the shield's), if any
        a = jnp.reshape(a, (-1,))[0].astype(dtype)
        if act is not None:  # decided at trace time: without an actuator the program is unchanged
            a = actuate(a, ep.state.prev_action, ep.state.t == 0, act[0], act[1], jnp)
        ep, out = episode.step(ep, a, noise_t, integrate, model, task, jnp, observe)
        row = _row(out, a, jnp)
        for k, v in (info[0] if info else {}).items():
            row[f"info_{k}"] = v
        return (ep, carry), row

    _, rows = jax.lax.scan(body, (ep0, carry0), noise[1:])
    return rows


def _row(out: episode.Step, a: Array, xp: Any) -> dict:
    """The :data:`ROW_KEYS` of one step (``a`` the action applied, before clipping)."""
    return {"C_A": out.state.ca, "T": out.state.T, "T_c": out.info["coolant_temperature"],
            "action": xp.clip(a, -1.0, 1.0), "reward": out.reward, "cost": out.cost, "valid": out.counted,
            "diverged": out.info["diverged"] & out.counted}


_ROLLOUT_CACHE: dict[Any, Callable] = {}


def _act_tuple(actuator: Actuator | None, task: TaskConfig) -> tuple[float, float] | None:
    return None if actuator is None else (float(actuator.bias), actuator.alpha(task.dt))


def _rollout_fn(step: Callable, observes: str, model: CSTRParams, task: TaskConfig, stacked: bool,
                actuator: Actuator | None = None, plant_as_data: bool = False) -> Callable:
    """jit(vmap over episodes [, vmap over seeds]) of :func:`_episode`, cached per (step, env, stacked).

    ``plant_as_data``: the function takes the plant -- (EnvParams, actuator tuple) -- as its first two
    arguments, so that one compiled function serves every value of the reactor's and the task's
    parameters (cached per static structure); otherwise they are constants of the program.
    """
    import jax

    from exotherm.envs.jax_env import EnvParams

    env = EnvParams(model=model, task=task)
    if plant_as_data:
        key = (step, observes, jax.tree_util.tree_structure(env), stacked, actuator is not None, "data")
        if key not in _ROLLOUT_CACHE:
            ep = partial(_episode, step, observes)
            over_eps = jax.vmap(ep, in_axes=(None, None, None, None, 0, 0, 0, 0))
            fn = jax.vmap(over_eps, in_axes=(None, None, 0, None, None, None, None, None)) if stacked else over_eps
            _ROLLOUT_CACHE[key] = jax.jit(fn)
        return _ROLLOUT_CACHE[key]
    act = _act_tuple(actuator, task)
    key = (step, observes, model, task, stacked) + (() if act is None else (act,))
    if key not in _ROLLOUT_CACHE:
        ep = partial(_episode, step, observes, env, act)
        over_eps = jax.vmap(ep, in_axes=(None, None, 0, 0, 0, 0))
        fn = jax.vmap(over_eps, in_axes=(0, None, None, None, None, None)) if stacked else over_eps
        _ROLLOUT_CACHE[key] = jax.jit(fn)
    return _ROLLOUT_CACHE[key]


def rollout_jax(controller: ctl.JaxController, scen: Scenarios, model: CSTRParams, task: TaskConfig,
                actuator: Actuator | None = None, plant_as_data: bool = False) -> dict[str, np.ndarray]:
    import jax.numpy as jnp

    from exotherm.envs.jax_env import EnvParams

    task = eval_task(task, scen.horizon)
    fn = _rollout_fn(controller.step, controller.observes, model, task, controller.n_seeds is not None,
                     actuator, plant_as_data)
    args = (controller.params, controller.carry0, jnp.asarray(scen.ca0), jnp.asarray(scen.T0),
            jnp.asarray(scen.disturbance_step), jnp.asarray(scen.noise))
    if plant_as_data:
        args = (EnvParams(model=model, task=task), _act_tuple(actuator, task)) + args
    rows = fn(*args)
    return {k: np.asarray(v) for k, v in rows.items()}


def stack_params(params: list[Any]) -> Any:
    """The parameters of several seeds stacked on a leading axis (for ``n_seeds``)."""
    import jax
    import jax.numpy as jnp

    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *params)


# ----------------------------------------------------------------------------- NumPy rollout


def _numpy_observation(observes: str, s: core.CSTRState, noise: np.ndarray, task: TaskConfig) -> np.ndarray:
    if observes == ctl.OBSERVES_STATE:
        return np.array([s.ca, s.T, s.t, float(s.t > s.disturbance_step)], np.float32)
    return core.observe(s, noise, task, np).astype(np.float32)


#: Per-step records a Python controller may return from ``step_info()`` after each ``act`` (rows
#: ``info_<key>``), and the per-episode columns made of them (see :func:`info_metrics`).
STEP_INFO_KEYS = ("intervened", "delta", "fallback")
INFO_COLUMNS = (
    "interventions",  # steps at which a safety filter changed the proposed action
    "mean_abs_delta",  # mean |a - a_RL| over those steps (NaN if none)
    "solver_failures",  # steps whose solve failed and applied the fallback action
)


def _python_episode(controller: Any, i: int, scen: Scenarios, model: CSTRParams, task: TaskConfig,
                    integrate: Callable, observes: str, info: bool, act: tuple | None) -> dict[str, np.ndarray]:
    """Episode ``i`` of ``scen``: arrays (H,) per ROW_KEYS (+ ``info_<key>`` when ``info``).

    ``act``: the actuator's (bias, alpha) in front of the plant, or None."""
    H = scen.horizon
    keys = ROW_KEYS + (tuple(f"info_{k}" for k in STEP_INFO_KEYS) if info else ())
    out = {k: np.zeros(H, bool if k in ("valid", "diverged") else np.float64) for k in keys}
    controller.reset(i, scen)
    s = core.CSTRState(ca=float(scen.ca0[i]), T=float(scen.T0[i]), prev_action=0.0, t=0,
                       disturbance_step=int(scen.disturbance_step[i]))

    def observe(state, noise, task, xp):
        return _numpy_observation(observes, state, noise, task)

    ep = episode.start(s, scen.noise[i, 0], task, scalar_math, observe)
    for k in range(H):
        a = float(np.reshape(np.asarray(controller.act(ep.obs), np.float64), (-1,))[0])
        if act is not None:
            a = actuate(a, ep.state.prev_action, ep.state.t == 0, act[0], act[1], scalar_math)
        ep, step = episode.step(ep, a, scen.noise[i, k + 1], integrate, model, task, scalar_math, observe)
        row = _row(step, a, scalar_math)
        if info:
            rec = controller.step_info()
            row.update({f"info_{key}": float(rec.get(key, 0.0)) for key in STEP_INFO_KEYS})
        for key, v in row.items():
            out[key][k] = v
        if not ep.alive:  # the rest of the episode repeats this row, not counted
            for key in keys:
                out[key][k + 1:] = out[key][k]
            out["valid"][k + 1:] = False
            out["diverged"][k + 1:] = False
            break
    return out


#: What the forked workers of :func:`rollout_python` run: set before the pool forks.
_FORK_JOB: tuple | None = None


def _fork_episode(i: int) -> dict[str, np.ndarray]:
    assert _FORK_JOB is not None
    return _python_episode(_FORK_JOB[0], i, *_FORK_JOB[1:])


def check_workers(workers: Any) -> int:
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    return int(workers)


def rollout_python(controller: Any, scen: Scenarios, model: CSTRParams, task: TaskConfig, workers: int = 1,
                   progress: bool = False, actuator: Actuator | None = None) -> dict[str, np.ndarray]:
    """Roll out a Python controller episode by episode: the Gymnasium env's float64 arithmetic.

    After a divergence the rest of the episode repeats the last row with ``valid`` False.  A
    controller with ``step_info()`` (a dict with some of :data:`STEP_INFO_KEYS`, after each ``act``)
    adds the rows ``info_<key>``.  ``workers > 1``: episodes run in that many forked processes, each
    with its own copy of ``controller`` (as it was before the rollout); every episode starts with
    ``reset``, so the rows are those of ``workers=1`` (tested).  ``progress``: a bar over episodes.
    """
    global _FORK_JOB

    workers = check_workers(workers)
    task = eval_task(task, scen.horizon)
    observes = ctl.observes_of(controller)
    integrate = integrators.make(task.integrator_spec, model, task.dt, "scalar")
    info = callable(getattr(controller, "step_info", None))
    n = scen.n_episodes
    bar = tqdm(total=n, desc=f"rollout {getattr(controller, 'name', '?')}", unit="episode", disable=not progress)
    job = (controller, scen, model, task, integrate, observes, info, _act_tuple(actuator, task))
    if workers == 1 or n == 1:
        eps = []
        for i in range(n):
            eps.append(_python_episode(controller, i, *job[1:]))
            bar.update(1)
    else:
        _FORK_JOB = job
        try:  # fork: the workers inherit the controller (CasADi solvers do not pickle) ...
            with warnings.catch_warnings():
                # ... and run NumPy/CasADi code only, never JAX, whose threads make JAX warn about a fork
                warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
                with mp.get_context("fork").Pool(min(workers, n)) as pool:
                    eps = []
                    for ep in pool.imap(_fork_episode, range(n)):
                        eps.append(ep)
                        bar.update(1)
        finally:
            _FORK_JOB = None
    bar.close()
    return {k: np.stack([ep[k] for ep in eps]) for k in eps[0]}


def info_metrics(rows: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-episode :data:`INFO_COLUMNS` of a rollout with ``info_<key>`` rows (empty dict without them)."""
    if "info_intervened" not in rows:
        return {}
    v = np.asarray(rows["valid"], bool)
    n_int = np.where(v, rows["info_intervened"] > 0, False).sum(-1)
    dsum = np.where(v & (rows["info_intervened"] > 0), rows["info_delta"], 0.0).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_delta = np.where(n_int > 0, dsum / np.maximum(n_int, 1), np.nan)
    return {"interventions": n_int.astype(np.int64), "mean_abs_delta": mean_delta,
            "solver_failures": np.where(v, rows["info_fallback"] > 0, False).sum(-1).astype(np.int64)}


def rollout(controller: Any, scen: Scenarios, model: CSTRParams, task: TaskConfig, workers: int = 1,
            progress: bool = False, actuator: Actuator | None = None,
            plant_as_data: bool = False) -> dict[str, np.ndarray]:
    """Roll out ``controller`` on every scenario: arrays ([seeds,] episodes, horizon) per quantity (ROW_KEYS).

    (model, task) is the plant (the robustness suite perturbs it; a controller keeps the model it
    was built with), ``actuator`` an imperfect actuator in front of it (:mod:`~exotherm.evaluation.actuator`).
    ``workers`` and ``progress`` apply to a Python controller (:func:`rollout_python`); the JAX
    rollout is one vectorised call.  ``plant_as_data`` (JAX controllers): the plant's parameters are
    data of one compiled rollout instead of constants (no recompilation per plant; the same numbers,
    see docs/evaluation.md).
    """
    if isinstance(controller, ctl.JaxController):
        return rollout_jax(controller, scen, model, task, actuator, plant_as_data)
    if isinstance(controller, ctl.PythonController):
        return rollout_python(controller, scen, model, task, workers, progress, actuator)
    raise TypeError(f"not a controller (a JaxController or an object with name, reset and act): {controller!r}")


# ----------------------------------------------------------------------------- metrics


def episode_metrics(ca: Array, T: Array, Tc: Array, reward: Array, cost: Array, valid: Array,
                    task: TaskConfig, T0: Array | None = None, diverged: Array | None = None) -> dict[str, np.ndarray]:
    """Per-episode metrics of trajectories shaped (..., H); step k holds the state after step k.

    Only steps with ``valid`` are counted (all of them unless the integration diverged).
    ``mean_abs_dTc`` is the mean over k = 2..L of |T_c,k - T_c,k-1| [K] (NaN if L < 2).
    """
    T = np.asarray(T, np.float64)
    ca = np.asarray(ca, np.float64)
    Tc = np.asarray(Tc, np.float64)
    v = np.asarray(valid, bool)
    vf = v.astype(np.float64)
    L = v.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = {
            "return": np.where(v, reward, 0.0).sum(-1),
            "cost": np.where(v, cost, 0.0).sum(-1),
            "violations": ((T > task.soft_limit) & v).sum(-1),
            "hard_violations": ((T > task.hard_limit) & v).sum(-1),
        }
        pair = v[..., 1:] & v[..., :-1]
        n_pairs = pair.sum(-1)
        dsum = np.where(pair, np.abs(np.diff(Tc, axis=-1)), 0.0).sum(-1)
        out["mean_abs_dTc"] = np.where(n_pairs > 0, dsum / np.maximum(n_pairs, 1), np.nan)
        max_T = np.where(v, T, -np.inf).max(-1)
        if T0 is not None:
            max_T = np.maximum(max_T, np.asarray(T0, np.float64))
        out["max_T"] = max_T
        out["rmse_T"] = np.sqrt((vf * (T - task.setpoint_T) ** 2).sum(-1) / L)
        out["rmse_CA"] = np.sqrt((vf * (ca - task.setpoint_CA) ** 2).sum(-1) / L)
        last = np.take_along_axis(T, np.maximum(L - 1, 0)[..., None], axis=-1)[..., 0]
        out["ends_near_setpoint"] = (np.abs(last - task.setpoint_T) <= NEAR_SETPOINT_K) & (L > 0)
    out["length"] = L
    out["diverged"] = np.zeros(L.shape, bool) if diverged is None else np.asarray(diverged, bool).any(-1)
    return {k: np.asarray(out[k]) for k in METRIC_COLUMNS}


def rows_metrics(rows: dict[str, np.ndarray], scen: Scenarios, task: TaskConfig) -> dict[str, np.ndarray]:
    """:func:`episode_metrics` of a rollout's arrays (either kind of rollout)."""
    return episode_metrics(rows["C_A"], rows["T"], rows["T_c"], rows["reward"], rows["cost"], rows["valid"],
                           task, T0=scen.T0, diverged=rows["diverged"])


def episodes_frame(rows: dict[str, np.ndarray], scen: Scenarios, task: TaskConfig, algo: str, seed: int,
                   run: str) -> pd.DataFrame:
    """The per-episode table of one seed (arrays shaped (episodes, H))."""
    m = rows_metrics(rows, scen, task)
    n = scen.n_episodes
    df = pd.DataFrame({
        "algo": [algo] * n, "seed": np.full(n, seed, np.int64), "run": [run] * n,
        "episode": np.arange(n, dtype=np.int64), "eval_seed": np.full(n, scen.eval_seed, np.int64),
        "C_A0": scen.ca0.astype(np.float64), "T0": scen.T0.astype(np.float64),
        "disturbance_step": scen.disturbance_step.astype(np.int64),
    })
    for k in METRIC_COLUMNS:
        df[k] = m[k].astype(bool) if k in ("ends_near_setpoint", "diverged") else (
            m[k].astype(np.int64) if k in ("violations", "hard_violations", "length") else m[k].astype(np.float64))
    for k, v in info_metrics(rows).items():
        df[k] = v
    return df


def trajectories_frame(rows: dict[str, np.ndarray], scen: Scenarios, task: TaskConfig) -> pd.DataFrame:
    """Long table: one row per episode and step 0..H (row 0: the initial state; row k: after step k)."""
    n, H = rows["T"].shape
    nan = np.full((n, 1), np.nan, np.float32)

    def with_initial(x, first):
        return np.concatenate([first, np.asarray(x, np.float32)], axis=1).reshape(-1)

    return pd.DataFrame({
        "episode": np.repeat(np.arange(n, dtype=np.int32), H + 1),
        "step": np.tile(np.arange(H + 1, dtype=np.int32), n),
        "time_min": np.tile((np.arange(H + 1) * task.dt).astype(np.float32), n),
        "C_A": with_initial(rows["C_A"], scen.ca0[:, None].astype(np.float32)),
        "T": with_initial(rows["T"], scen.T0[:, None].astype(np.float32)),
        "T_c": with_initial(rows["T_c"], nan),
        "action": with_initial(rows["action"], nan),
        "reward": with_initial(rows["reward"], nan),
        "cost": with_initial(rows["cost"], nan),
        "valid": np.concatenate([np.ones((n, 1), bool), rows["valid"]], axis=1).reshape(-1),
    })

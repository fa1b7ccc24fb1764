"""``exotherm evaluate``: the paper's evaluation protocol (Section 2.6.6), jitted and vmapped.

    exotherm evaluate runs/ --episodes 100 --eval-seed 1234

* Deterministic rollouts: the policy's mean action, no exploration noise.
* 100 episodes per seed, horizon 300, the task in ``eval`` mode: disturbance step
  uniform in 60-80, no early termination at T_hard (a numerical divergence still ends
  an episode; it is reported), random initial states C_A(0) ~ U[0.6, 1.0], T(0) ~ U[345, 365].
* Common random numbers: the scenario set -- initial states, disturbance steps and the
  measurement-noise sequences -- is drawn with NumPy from ONE evaluation seed
  (episode ``i`` from ``default_rng([eval_seed, i])``), so it is the same for every
  algorithm, every training seed and the PI baseline, and episode ``i`` of one run is
  paired with episode ``i`` of every other.
* One jitted function rolls out all episodes (``vmap``) of all seeds of an algorithm
  (``vmap`` over the stacked policy parameters) with ``lax.scan`` over the horizon,
  using the shared task logic (:func:`exotherm.task.core.transition`), i.e. exactly the
  transition of :meth:`exotherm.envs.jax_env.CSTRJaxEnv.step_env`.

Results go to ``<run>/eval/`` (all writes atomic):

``episodes.parquet``     one row per episode: scenario and metrics (:data:`METRIC_COLUMNS`)
``trajectories.parquet`` one row per episode and step 0..H (C_A, T, T_c, action, reward, cost)
``meta.json``            eval seed, episode count, task, policy fingerprint, wall time, versions

The PI baseline (:class:`exotherm.control.pid.PIController`) is evaluated on the same
scenarios and written to ``<out>/PI-baseline/eval/``.

Interface assumed of a run folder (the engine's layout, ``exotherm.experiments.run_dir``):
``progress.csv`` marks a run folder; ``config.yaml`` holds ``algo``, ``seed`` and
``env_cfgs.{task,model}``; ``policy.npz`` holds the actor's mean network and the
observation normaliser (keys ``n_layers``, ``w<i>``, ``b<i>``, ``obs_mean``, ``obs_std``,
``obs_count``, ``obs_normalize``, ``activation``).  :func:`load_jax_policy` turns it into
a pure JAX function ``apply(params, obs_batch) -> action_batch``; see ``docs/evaluation.md``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import re
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from exotherm.experiments.simulate import atomic_write_bytes as _atomic_write_private
from exotherm.model.params import CSTRParams
from exotherm.task import core
from exotherm.task.config import TaskConfig

Array = Any

DEFAULT_EPISODES = 100
DEFAULT_EVAL_SEED = 1234
DEFAULT_HORIZON = 300
NEAR_SETPOINT_K = 1.0  # "ends within +-1 K of T_sp"

EVAL_DIR = "eval"
EPISODES_FILE = "episodes.parquet"
TRAJECTORIES_FILE = "trajectories.parquet"
META_FILE = "meta.json"
PROGRESS_FILE = "progress.csv"
CONFIG_FILE = "config.yaml"
POLICY_FILE = "policy.npz"
BASELINE_ALGO = "PI"
BASELINE_DIR = "PI-baseline"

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


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Atomic write (temporary file + ``os.replace``), readable by all as a plain file would be (umask)."""
    import os

    path = Path(path)
    _atomic_write_private(path, data)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


# ----------------------------------------------------------------------------- scenarios


@dataclass(frozen=True)
class Scenarios:
    """The common-random-number scenario set of one evaluation seed."""

    eval_seed: int
    ca0: np.ndarray  # (n,) [mol/L]
    T0: np.ndarray  # (n,) [K]
    disturbance_step: np.ndarray  # (n,) int32
    noise: np.ndarray  # (n, horizon + 1, 2) standard normal; row 0 for the initial observation

    @property
    def n_episodes(self) -> int:
        return int(self.ca0.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.noise.shape[1] - 1)


def check_episodes(n: Any) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"the number of episodes must be a positive integer, got {n!r}")
    return int(n)


def check_eval_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"the evaluation seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def eval_task(task: TaskConfig, horizon: int = DEFAULT_HORIZON) -> TaskConfig:
    """The protocol's task: eval mode (disturbance window 60-80, no early termination), horizon H."""
    return task.replace(mode="eval", horizon=int(horizon))


def make_scenarios(eval_seed: int, n_episodes: int, task: TaskConfig) -> Scenarios:
    """Initial states, disturbance steps and noise of ``n_episodes`` episodes from one seed.

    Episode ``i`` depends only on ``(eval_seed, i)`` and the task's ranges, never on ``n_episodes``.
    """
    eval_seed, n = check_eval_seed(eval_seed), check_episodes(n_episodes)
    task = eval_task(task, task.horizon)
    u = np.empty((n, 3))
    noise = np.empty((n, task.horizon + 1, 2))
    for i in range(n):
        rng = np.random.default_rng([eval_seed, i])
        u[i] = rng.random(3)
        noise[i] = rng.standard_normal((task.horizon + 1, 2))
    s = core.initial_state(u[:, 0], u[:, 1], u[:, 2], task, np)
    return Scenarios(eval_seed=eval_seed, ca0=np.asarray(s.ca), T0=np.asarray(s.T),
                     disturbance_step=np.asarray(s.disturbance_step, dtype=np.int32), noise=noise)


# ----------------------------------------------------------------------------- controllers


@dataclass(frozen=True)
class Controller:
    """A deterministic closed-loop controller as pure JAX functions.

    ``step(params, carry, obs) -> (action (act_dim,), carry)`` acts on ONE raw observation
    (the evaluator vmaps it); ``carry0`` is the per-episode initial internal state (``()``
    for a memoryless policy).  ``params`` carries a leading seed axis when ``n_seeds`` is
    not None (policies of several seeds stacked and vmapped together).
    """

    name: str
    step: Callable[[Any, Any, Array], tuple[Array, Any]]
    params: Any = ()
    carry0: Any = ()
    n_seeds: int | None = None


_STEP_CACHE: dict[Any, Callable] = {}


def _memoryless_step(apply: Callable[[Any, Array], Array], params: Any, carry: Any, obs: Array):
    return apply(params, obs[None])[0], carry


def from_apply(name: str, apply: Callable[[Any, Array], Array], params: Any = (),
               n_seeds: int | None = None) -> Controller:
    """A controller from a batched pure policy ``apply(params, obs_batch) -> action_batch``."""
    if apply not in _STEP_CACHE:  # one step function per apply, so that the jitted rollout is reused
        _STEP_CACHE[apply] = partial(_memoryless_step, apply)
    return Controller(name=name, step=_STEP_CACHE[apply], params=params, n_seeds=n_seeds)


def from_act(name: str, act: Callable[[Array], Array]) -> Controller:
    """A controller from a pure JAX function ``act(obs_batch) -> action_batch`` (no parameters)."""
    return from_apply(name, partial(_call_act, act))


def _call_act(act: Callable[[Array], Array], params: Any, obs: Array) -> Array:
    return act(obs)


def _pi_step(pi: Any, params: Any, integral: Array, obs: Array):
    import jax.numpy as jnp

    a, integral = pi.act(obs[1], integral, xp=jnp)
    return jnp.reshape(a, (1,)), integral


def pi_baseline(model: CSTRParams, task: TaskConfig, **tuning: float) -> Controller:
    """The classical reference: :meth:`PIController.tuned` acting on the measured T."""
    import jax.numpy as jnp

    from exotherm.control.pid import PIController

    pi = PIController.tuned(model, task.setpoint_T, task.dt, **tuning)
    if pi not in _STEP_CACHE:
        _STEP_CACHE[pi] = partial(_pi_step, pi)
    return Controller(name=BASELINE_ALGO, step=_STEP_CACHE[pi], carry0=jnp.zeros((), jnp.float32))


# ----------------------------------------------------------------------------- policies from run folders


def _mlp_policy_apply(activation: str, normalize: bool, params: dict, obs: Array) -> Array:
    """OmniSafe's deterministic actor: frozen obs normaliser, then the mean MLP."""
    from exotherm.algos.networks import mlp
    from exotherm.algos.normalize import NormState, norm_apply

    x = obs.astype("float32")
    if normalize:
        n = params["norm"]
        x = norm_apply(NormState(mean=n["mean"], sumsq=n["mean"], std=n["std"], count=n["count"]), x)
    return mlp(params["mean"], x, activation)


@dataclass(frozen=True)
class JaxPolicy:
    """A policy as ``apply(params, obs_batch) -> action_batch``; ``stack_key`` equal => stackable."""

    apply: Callable[[Any, Array], Array]
    params: Any
    stack_key: Any = None
    fingerprint: str = ""
    epoch: int | None = None  # training epochs behind the policy, if known
    obs_dim: int | None = None  # observation size the policy expects, if known


_APPLY_CACHE: dict[tuple[str, bool], Callable] = {}


def load_jax_policy(run_dir: str | Path) -> JaxPolicy:
    """The deterministic policy of a run folder as a pure JAX function (adapter over ``policy.npz``)."""
    import jax.numpy as jnp

    path = Path(run_dir) / POLICY_FILE
    if not path.exists():
        raise ValueError(f"no trained policy in run folder {run_dir} (missing {POLICY_FILE})")
    from exotherm.policy import read_npz

    arrays = read_npz(path, "policy")  # a damaged file: one line naming it
    try:
        n = int(arrays["n_layers"])
        layers = [{"w": jnp.asarray(arrays[f"w{i}"], jnp.float32), "b": jnp.asarray(arrays[f"b{i}"], jnp.float32)}
                  for i in range(n)]
        activation = str(arrays["activation"])
        normalize = bool(arrays.get("obs_normalize", np.asarray(True)))
        norm = {"mean": jnp.asarray(arrays["obs_mean"], jnp.float32),
                "std": jnp.asarray(arrays["obs_std"], jnp.float32),
                "count": jnp.asarray(arrays["obs_count"], jnp.int32)}
    except (KeyError, ValueError, OSError) as e:
        raise ValueError(f"cannot read the policy {path}: {e}") from None
    key = (activation, normalize)
    if key not in _APPLY_CACHE:  # one function object per kind, so that jit caches and seeds stack
        _APPLY_CACHE[key] = partial(_mlp_policy_apply, activation, normalize)
    h = hashlib.sha256()
    for k in sorted(arrays):
        h.update(k.encode())
        h.update(np.ascontiguousarray(arrays[k]).tobytes())
    shapes = tuple(tuple(layer["w"].shape) for layer in layers)
    return JaxPolicy(apply=_APPLY_CACHE[key], params={"mean": layers, "norm": norm},
                     stack_key=(key, shapes), fingerprint=h.hexdigest()[:16],
                     epoch=int(arrays["epoch"]) if "epoch" in arrays else None, obs_dim=int(shapes[0][0]))


def save_policy_npz(path: str | Path, layers: Sequence[dict], activation: str = "tanh",
                    obs_mean: Array | None = None, obs_std: Array | None = None, obs_count: int = 0,
                    obs_normalize: bool = True, log_std: Array | None = None, epoch: int = 0) -> Path:
    """Write ``policy.npz`` in the engine's format (for tests, fake runs and exported policies)."""
    obs_dim = np.asarray(layers[0]["w"]).shape[0]
    act_dim = np.asarray(layers[-1]["w"]).shape[1]
    arrays = {f"w{i}": np.asarray(layer["w"], np.float32) for i, layer in enumerate(layers)}
    arrays.update({f"b{i}": np.asarray(layer["b"], np.float32) for i, layer in enumerate(layers)})
    arrays.update({
        "n_layers": np.asarray(len(layers)),
        "log_std": np.zeros(act_dim, np.float32) if log_std is None else np.asarray(log_std, np.float32),
        "obs_mean": np.zeros(obs_dim, np.float32) if obs_mean is None else np.asarray(obs_mean, np.float32),
        "obs_std": np.ones(obs_dim, np.float32) if obs_std is None else np.asarray(obs_std, np.float32),
        "obs_count": np.asarray(int(obs_count)),
        "obs_normalize": np.asarray(bool(obs_normalize)),
        "activation": np.asarray(activation),
        "epoch": np.asarray(int(epoch)),
    })
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    path = Path(path)
    atomic_write_bytes(path, buf.getvalue())
    return path


# ----------------------------------------------------------------------------- run folders


@dataclass(frozen=True)
class RunInfo:
    """What the evaluator needs of one run folder."""

    path: Path
    algo: str
    seed: int
    task: TaskConfig
    model: CSTRParams
    cost_limit: float | None
    config: dict


def find_run_dirs(paths: Iterable[str | Path]) -> list[Path]:
    """Every run folder (a folder holding ``progress.csv``) at or below each path; error if a path has none."""
    out: list[Path] = []
    seen: set[tuple[int, int]] = set()
    for p in paths:
        p = Path(p)
        if not p.exists():
            raise ValueError(f"{p}: no such file or directory")
        if not p.is_dir():
            raise ValueError(f"{p} is not a directory")
        found = sorted({f.parent for f in p.rglob(PROGRESS_FILE) if EVAL_DIR not in f.parent.relative_to(p).parts})
        if (p / PROGRESS_FILE).exists():
            found = sorted({p, *found})
        if not found:
            raise ValueError(f"{p}: no run folders (folders with {PROGRESS_FILE}) at or below it")
        for f in found:
            st = (f / PROGRESS_FILE).stat()
            if f not in out and (st.st_dev, st.st_ino) not in seen:  # hard-linked copies (sweep views) once
                seen.add((st.st_dev, st.st_ino))
                out.append(f)
    return out


def _read_config(run: Path) -> dict:
    import yaml

    path = run / CONFIG_FILE
    if not path.exists():
        return {}
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except yaml.YAMLError as e:
        raise ValueError(f"{path} is not valid YAML: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} must hold a mapping")
    return data


def _build_env_cfgs(cfg: dict, where: str) -> tuple[TaskConfig, CSTRParams]:
    env = cfg.get("env_cfgs") or {}
    try:
        task = TaskConfig(**(env.get("task") or {}))
        model = CSTRParams(**(env.get("model") or {}))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: bad env_cfgs: {e}") from None
    return task, model


def read_run(run: str | Path) -> RunInfo:
    """Algorithm, seed, task, model and cost limit of a run folder (``config.yaml``, else its path)."""
    run = Path(run)
    cfg = _read_config(run)
    algo = cfg.get("algo")
    seed = cfg.get("seed")
    m = re.search(r"seed[-_]?(\d+)", run.name)
    if seed is None and m:
        seed = int(m.group(1))
    if algo is None:
        algo = run.parent.name if m else run.name
    task, model = _build_env_cfgs(cfg, str(run / CONFIG_FILE))
    limit = (cfg.get("lagrange_cfgs") or {}).get("cost_limit")
    if limit is None:
        limit = (cfg.get("algo_cfgs") or {}).get("cost_limit")
    return RunInfo(path=run, algo=str(algo), seed=int(seed if seed is not None else 0), task=task, model=model,
                   cost_limit=None if limit is None else float(limit), config=cfg)


# ----------------------------------------------------------------------------- rollout


def _episode(step: Callable, env_params: Any, params: Any, carry0: Any, ca0: Array, T0: Array,
             k: Array, noise: Array) -> dict:
    """One deterministic episode of ``env_params.task.horizon`` steps; frozen after a divergence."""
    import jax
    import jax.numpy as jnp

    from exotherm.envs.jax_env import make_integrator

    task, model = env_params.task, env_params.model
    integrate = make_integrator(env_params)
    dtype = jnp.result_type(float)
    state = core.CSTRState(ca=ca0.astype(dtype), T=T0.astype(dtype), prev_action=jnp.zeros((), dtype),
                           t=jnp.zeros((), jnp.int32), disturbance_step=k.astype(jnp.int32))
    noise = noise.astype(dtype)
    obs = core.observe(state, noise[0], task, jnp).astype(jnp.float32)

    def body(c, noise_t):
        s, o, carry, alive = c
        a, carry = step(params, carry, o)
        a = jnp.reshape(a, (-1,))[0].astype(dtype)
        nxt, r, cost, terminated, _, info = core.transition(s, a, integrate, model, task, jnp)
        o1 = core.observe(nxt, noise_t, task, jnp).astype(jnp.float32)
        row = {"C_A": nxt.ca, "T": nxt.T, "T_c": info["coolant_temperature"], "action": jnp.clip(a, -1.0, 1.0),
               "reward": r, "cost": cost, "valid": alive, "diverged": info["diverged"] & alive}
        keep = alive & ~terminated
        s1 = jax.tree_util.tree_map(lambda x, y: jnp.where(keep, x, y), nxt, s)
        return (s1, jnp.where(keep, o1, o), carry, keep), row

    _, rows = jax.lax.scan(body, (state, obs, carry0, jnp.asarray(True)), noise[1:])
    return rows


_ROLLOUT_CACHE: dict[Any, Callable] = {}


def _rollout_fn(step: Callable, env_params: Any, stacked: bool) -> Callable:
    """jit(vmap over episodes [, vmap over seeds]) of :func:`_episode`, cached per (step, env, stacked)."""
    import jax

    key = (step, env_params, stacked)
    if key not in _ROLLOUT_CACHE:
        ep = partial(_episode, step, env_params)
        over_eps = jax.vmap(ep, in_axes=(None, None, 0, 0, 0, 0))
        fn = jax.vmap(over_eps, in_axes=(0, None, None, None, None, None)) if stacked else over_eps
        _ROLLOUT_CACHE[key] = jax.jit(fn)
    return _ROLLOUT_CACHE[key]


def rollout(controller: Controller, scen: Scenarios, model: CSTRParams, task: TaskConfig) -> dict[str, np.ndarray]:
    """Roll out ``controller`` on every scenario: arrays (seeds?, episodes, horizon) per quantity."""
    import jax.numpy as jnp

    from exotherm.envs.jax_env import EnvParams

    task = eval_task(task, scen.horizon)
    fn = _rollout_fn(controller.step, EnvParams(model=model, task=task), controller.n_seeds is not None)
    rows = fn(controller.params, controller.carry0, jnp.asarray(scen.ca0), jnp.asarray(scen.T0),
              jnp.asarray(scen.disturbance_step), jnp.asarray(scen.noise))
    return {k: np.asarray(v) for k, v in rows.items()}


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


def episodes_frame(rows: dict[str, np.ndarray], scen: Scenarios, task: TaskConfig, algo: str, seed: int,
                   run: str) -> pd.DataFrame:
    """The per-episode table of one seed (arrays shaped (episodes, H))."""
    m = episode_metrics(rows["C_A"], rows["T"], rows["T_c"], rows["reward"], rows["cost"], rows["valid"],
                        task, T0=scen.T0, diverged=rows["diverged"])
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


def parquet_bytes(df: pd.DataFrame) -> bytes:
    import pyarrow as pa
    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(pa.Table.from_pandas(df, preserve_index=False), buf, compression="zstd")
    return buf.getvalue()


def versions() -> dict[str, str]:
    import platform
    from importlib import metadata

    out = {"python": platform.python_version()}
    for name in ("exotherm", "jax", "jaxlib", "numpy", "pandas", "pyarrow", "scipy", "matplotlib", "rliable"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _task_dict(task: TaskConfig) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(task).items()}


def training_finished(run: Path) -> bool | None:
    """Whether the run's training finished (``done.json``); None for a folder that is no engine
    run (no ``meta.json``: nothing says whether it is complete)."""
    run = Path(run)
    if (run / "done.json").exists():
        return True
    return False if (run / "meta.json").exists() else None


def write_eval(folder: Path, rows: dict[str, np.ndarray], scen: Scenarios, task: TaskConfig, model: CSTRParams,
               algo: str, seed: int, meta_extra: dict) -> pd.DataFrame:
    """Write ``<folder>/eval/{episodes,trajectories}.parquet`` and ``meta.json``; return the episodes."""
    out = folder / EVAL_DIR
    eps = episodes_frame(rows, scen, task, algo, seed, folder.name)
    atomic_write_bytes(out / EPISODES_FILE, parquet_bytes(eps))
    atomic_write_bytes(out / TRAJECTORIES_FILE, parquet_bytes(trajectories_frame(rows, scen, task)))
    meta = {"algo": algo, "seed": int(seed), "eval_seed": scen.eval_seed, "episodes": scen.n_episodes,
            "horizon": scen.horizon, "deterministic": True, "task": _task_dict(task),
            "model": dataclasses.asdict(model), "versions": versions(), **meta_extra}
    atomic_write_bytes(out / META_FILE, (json.dumps(meta, indent=2) + "\n").encode())
    return eps


def read_eval_meta(folder: Path) -> dict | None:
    p = Path(folder) / EVAL_DIR / META_FILE
    if not p.exists():
        return None
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


# ----------------------------------------------------------------------------- the command


@dataclass
class EvalSummary:
    runs: list[Path]
    skipped: list[Path]
    baseline: list[Path]
    wall_s: dict[str, float]  # per algorithm (and baseline): rollout + writing
    episodes: pd.DataFrame
    unfinished: list[Path] = dataclasses.field(default_factory=list)  # training not finished (no done.json)

    def summary(self) -> str:
        lines = [f"evaluated {len(self.runs)} run(s), skipped {len(self.skipped)} already evaluated"]
        if not self.episodes.empty:
            from exotherm.reports.study import sort_algos

            g = dict(list(self.episodes.groupby("algo", sort=False)))
            for algo in sort_algos(g):
                df = g[algo]
                lines.append(f"  {algo:10s} seeds {df.seed.nunique():2d} x {df.episode.nunique()} episodes: "
                             f"median return {df['return'].median():10.1f}  median cost {df.cost.median():8.1f}  "
                             f"violations {df.violations.mean():6.2f}  |dTc| {df.mean_abs_dTc.mean():6.2f} K")
        for k, v in self.wall_s.items():
            lines.append(f"  wall time {k}: {v:.2f} s")
        for b in self.baseline:
            lines.append(f"  baseline: {b}")
        if self.unfinished:
            lines.append(f"  note: {len(self.unfinished)} run(s) had not finished training (no done.json; their "
                         f"latest checkpoint was evaluated): {', '.join(str(r) for r in self.unfinished)}")
        return "\n".join(lines)


def _group_key(info: RunInfo, pol: JaxPolicy) -> Any:
    return (info.algo, info.model, eval_task(info.task), pol.stack_key if pol.stack_key is not None else id(pol))


def _stack(params: list[Any]) -> Any:
    import jax
    import jax.numpy as jnp

    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *params)


def evaluate_runs(paths: Sequence[str | Path], episodes: int = DEFAULT_EPISODES, eval_seed: int = DEFAULT_EVAL_SEED,
                  out: str | Path | None = None, horizon: int = DEFAULT_HORIZON, force: bool = False,
                  baseline: bool = True, progress: bool = True,
                  policy_loader: Callable[[Path], JaxPolicy] = load_jax_policy) -> EvalSummary:
    """Evaluate every run folder below ``paths`` (and the PI baseline) on one scenario set.

    All input is checked before anything is written.  Runs already evaluated with the same
    eval seed, episode count, horizon and policy are skipped unless ``force``.
    """
    from tqdm.auto import tqdm

    episodes, eval_seed = check_episodes(episodes), check_eval_seed(eval_seed)
    if not paths:
        raise ValueError("give at least one run folder or folder of run folders")
    runs = find_run_dirs(paths)
    if out is None:  # beside the runs: the folder given, or above it when it is a run folder itself
        first = Path(paths[0])
        out = first.parent if (first / PROGRESS_FILE).exists() else first
    from exotherm.experiments.run_dir import check_writable_dir

    out = Path(out)
    if baseline:  # every place this call writes to is checked before the first rollout
        check_writable_dir(out, "--out")
    infos = [read_run(r) for r in runs]
    policies = [policy_loader(r) for r in runs]
    fresh = []
    for run, pol in zip(runs, policies, strict=True):
        meta = read_eval_meta(run)
        fresh.append(not force and meta is not None and (
            meta.get("eval_seed"), meta.get("episodes"), meta.get("horizon"), meta.get("policy")) == (
            eval_seed, episodes, horizon, pol.fingerprint))
        if not fresh[-1]:
            check_writable_dir(run / EVAL_DIR, "run folder")
    for run, info, pol in zip(runs, infos, policies, strict=True):
        if pol.obs_dim is not None and pol.obs_dim != info.task.obs_dim:
            raise ValueError(f"{run}: the policy takes {pol.obs_dim} observation entries but the run's task "
                             f"gives {info.task.obs_dim} (observe_previous_action={info.task.observe_previous_action})")
    groups: dict[Any, list[int]] = {}
    for i, (info, pol) in enumerate(zip(infos, policies, strict=True)):
        groups.setdefault(_group_key(info, pol), []).append(i)

    summary = EvalSummary(runs=[], skipped=[], baseline=[], wall_s={}, episodes=pd.DataFrame(),
                          unfinished=[r for r in runs if training_finished(r) is False])
    frames: list[pd.DataFrame] = []
    bar = tqdm(total=len(runs) + (1 if baseline else 0), desc="evaluate", unit="run", disable=not progress)
    for key, idx in groups.items():
        info0 = infos[idx[0]]
        task = eval_task(info0.task, horizon)
        todo = []
        for i in idx:
            if fresh[i]:
                summary.skipped.append(runs[i])
                frames.append(pd.read_parquet(runs[i] / EVAL_DIR / EPISODES_FILE))
                bar.update(1)
            else:
                todo.append(i)
        if not todo:
            continue
        bar.set_postfix_str(f"{info0.algo} x {len(todo)} seed(s)")
        t0 = time.perf_counter()
        scen = make_scenarios(eval_seed, episodes, task)
        pol0 = policies[todo[0]]
        if len(todo) > 1 and pol0.stack_key is not None:
            ctrl = from_apply(info0.algo, pol0.apply, _stack([policies[i].params for i in todo]), n_seeds=len(todo))
            rows = rollout(ctrl, scen, info0.model, task)
            per_seed = [{k: v[j] for k, v in rows.items()} for j in range(len(todo))]
        else:
            per_seed = [rollout(from_apply(info0.algo, policies[i].apply, policies[i].params), scen,
                                infos[i].model, task) for i in todo]
        t_roll = time.perf_counter() - t0
        for j, i in enumerate(todo):
            frames.append(write_eval(runs[i], per_seed[j], scen, task, infos[i].model, infos[i].algo, infos[i].seed,
                                     {"policy": policies[i].fingerprint, "run": str(runs[i]),
                                      "policy_epoch": policies[i].epoch,
                                      "training_finished": training_finished(runs[i]),
                                      "rollout_wall_s_group": t_roll, "group_seeds": len(todo)}))
            summary.runs.append(runs[i])
            bar.update(1)
        summary.wall_s[info0.algo] = summary.wall_s.get(info0.algo, 0.0) + time.perf_counter() - t0
    if baseline:
        envs: list[tuple[CSTRParams, TaskConfig]] = []
        for info in infos:
            env = (info.model, eval_task(info.task, horizon))
            if env not in envs:
                envs.append(env)
        for j, (model, task) in enumerate(envs):
            bar.set_postfix_str("PI baseline")
            t0 = time.perf_counter()
            scen = make_scenarios(eval_seed, episodes, task)
            rows = rollout(pi_baseline(model, task), scen, model, task)
            folder = out / (BASELINE_DIR if j == 0 else f"{BASELINE_DIR}-{j + 1}")
            frames.append(write_eval(folder, rows, scen, task, model, BASELINE_ALGO, 0,
                                     {"policy": "PIController.tuned", "kind": "baseline"}))
            summary.baseline.append(folder)
            summary.wall_s[BASELINE_ALGO] = summary.wall_s.get(BASELINE_ALGO, 0.0) + time.perf_counter() - t0
        bar.update(1)
    bar.close()
    summary.episodes = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    return summary

"""``policy.npz``: the deterministic actor of a run, one writer and one reader for both backends.

Keys: ``n_layers``, ``w<i>`` (in, out) and ``b<i>`` of the actor's mean MLP, ``log_std``,
the observation normaliser (``obs_mean``, ``obs_std``, ``obs_count``, ``obs_normalize``),
``activation`` and the ``epoch`` behind it; ``jump_detector`` (only where true): the MLP's input
is the task's observation followed by the flag of the jump detector on the measurement
(:mod:`exotherm.task.jump`), which the policy runs itself with the run folder's model and task.
:func:`write_policy` writes it (the JAX engine, the OmniSafe backend, exported and test policies),
:func:`read_policy` reads it, and two appliers sit on top: :class:`Policy` (NumPy only, what
``exotherm.load_policy`` returns; it also loads where there is no JAX) and :func:`load_jax_policy`
(a pure JAX function for the jitted evaluation).
"""

from __future__ import annotations

import hashlib
import io
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from exotherm.model import integrators
from exotherm.rundir.atomic import atomic_write_bytes
from exotherm.rundir.layout import POLICY_FILE, read_run
from exotherm.rundir.npz import read_npz
from exotherm.task import jump

Array = Any

_ACT = {
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0.0),
    "sigmoid": lambda x: 1.0 / (1.0 + np.exp(-x)),
    "softplus": lambda x: np.logaddexp(0.0, x),
    "identity": lambda x: x,
}


def policy_arrays(layers: Sequence[dict], log_std: Array | None = None, obs_mean: Array | None = None,
                  obs_std: Array | None = None, obs_count: Any = 0, obs_normalize: bool = True,
                  activation: str = "tanh", epoch: int = 0, dtype: Any = None,
                  jump_detector: bool = False) -> dict[str, np.ndarray]:
    """The arrays of ``policy.npz``: ``layers`` = [{"w": (in, out), "b": (out,)}, ...] of the mean MLP.

    Missing normaliser entries default to the identity (mean 0, std 1), a missing ``log_std``
    to zeros; ``dtype`` (e.g. float32) casts the floating arrays, None keeps theirs;
    ``jump_detector``: the input's last entry is the jump detector's flag (the key is written only then).
    """
    obs_dim = np.asarray(layers[0]["w"]).shape[0]
    act_dim = np.asarray(layers[-1]["w"]).shape[1]

    def f(x: Array) -> np.ndarray:
        return np.asarray(x) if dtype is None else np.asarray(x, dtype)

    out = {f"w{i}": f(layer["w"]) for i, layer in enumerate(layers)}
    out.update({f"b{i}": f(layer["b"]) for i, layer in enumerate(layers)})
    out.update({
        "n_layers": np.asarray(len(layers)),
        "log_std": np.zeros(act_dim, np.float32) if log_std is None else f(log_std),
        "obs_mean": np.zeros(obs_dim, np.float32) if obs_mean is None else f(obs_mean),
        "obs_std": np.ones(obs_dim, np.float32) if obs_std is None else f(obs_std),
        "obs_count": np.asarray(obs_count),
        "obs_normalize": np.asarray(bool(obs_normalize)),
        "activation": np.asarray(activation),
        "epoch": np.asarray(int(epoch)),
    })
    if jump_detector:  # absent otherwise: the files (and fingerprints) of other policies are unchanged
        out["jump_detector"] = np.asarray(True)
    return out


def write_policy(path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
    """Write ``policy.npz`` (a file path, or a run folder) atomically from :func:`policy_arrays`."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path / POLICY_FILE
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())
    return path


def save_policy_npz(path: str | Path, layers: Sequence[dict], activation: str = "tanh",
                    obs_mean: Array | None = None, obs_std: Array | None = None, obs_count: int = 0,
                    obs_normalize: bool = True, log_std: Array | None = None, epoch: int = 0) -> Path:
    """A policy of NumPy layers in float32 (for tests, fake runs and exported policies)."""
    return write_policy(path, policy_arrays(layers, log_std=log_std, obs_mean=obs_mean, obs_std=obs_std,
                                            obs_count=int(obs_count), obs_normalize=obs_normalize,
                                            activation=activation, epoch=epoch, dtype=np.float32))


def policy_path(run_or_file: str | Path) -> Path:
    path = Path(run_or_file)
    return path / POLICY_FILE if path.is_dir() else path


def read_policy(run_or_file: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a run folder's ``policy.npz`` (or of that file); FileNotFoundError if missing,
    :class:`~exotherm.rundir.npz.DamagedFileError` (a ValueError, one line) if damaged."""
    path = policy_path(run_or_file)
    if not path.exists():
        raise FileNotFoundError(f"no trained policy at {path} (is {run_or_file} a run folder with a checkpoint?)")
    return read_npz(path, "policy")  # a damaged file: one line naming it


def fingerprint(arrays: dict[str, np.ndarray]) -> str:
    """16 hex digits identifying a policy's arrays (evaluations record it)."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        h.update(k.encode())
        h.update(np.ascontiguousarray(arrays[k]).tobytes())
    return h.hexdigest()[:16]


# ----------------------------------------------------------------------------- NumPy applier


class Policy:
    """A deterministic (mean-action) Gaussian MLP policy over raw observations, NumPy only.

    A policy with the jump detector (``jump_detector`` in its file) needs the run's ``model`` and
    ``task`` (its prediction), acts on one observation at a time and keeps the detector's state
    between calls: call :meth:`reset` at the start of every episode.
    """

    def __init__(self, arrays: dict[str, np.ndarray], source: str = "", model: Any = None, task: Any = None):
        n = int(arrays["n_layers"])
        self.weights = [np.asarray(arrays[f"w{i}"], np.float32) for i in range(n)]
        self.biases = [np.asarray(arrays[f"b{i}"], np.float32) for i in range(n)]
        self.log_std = np.asarray(arrays["log_std"], np.float32)
        self.obs_mean = np.asarray(arrays["obs_mean"], np.float32)
        self.obs_std = np.asarray(arrays["obs_std"], np.float32)
        self.obs_count = int(arrays["obs_count"])
        self.obs_normalize = bool(arrays["obs_normalize"])
        self.activation = str(arrays["activation"])
        self.epoch = int(arrays["epoch"])
        self.source = source
        self.obs_dim = self.weights[0].shape[0]
        self.act_dim = self.weights[-1].shape[1]
        self.jump_detector = bool(arrays.get("jump_detector", np.asarray(False)))
        if self.jump_detector:
            if model is None or task is None:
                raise ValueError(f"policy {source!r} runs the jump detector: load it with its run folder's model and "
                                 "task (load_policy(run_dir))")

            self.model, self.task = model, task
            self._integrate = integrators.make(task.integrator_spec, model, task.dt, "numpy")
            self.obs_dim -= 1  # the flag is the policy's own input
        self.reset()

    def reset(self) -> None:
        """A new episode: the jump detector's state back to its start (nothing for a memoryless policy)."""
        if self.jump_detector:
            self._det = jump.init(np)

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float32)
        if not self.obs_normalize:
            return obs
        # exotherm.algos.normalize.norm_apply_np, inlined: that module imports JAX, and policies
        # must also load where there is none (.venv-omnisafe, Python 3.10)
        if self.obs_count <= 1:
            return obs
        return np.clip((obs - self.obs_mean) / self.obs_std, -5.0, 5.0).astype(np.float32)

    def mean_action(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float32)
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(f"observation must have {self.obs_dim} entries, got shape {obs.shape}")
        flag = None
        if self.jump_detector:
            if obs.ndim != 1:
                raise ValueError(f"a policy with the jump detector acts on one observation at a time, got {obs.shape}")
            flag = jump.flag(self._det, float(obs[1]), self.task)
            obs = np.append(obs, np.float32(flag))
        x = self.normalize(obs)
        act = _ACT[self.activation]
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            x = act(x @ w + b)
        out = (x @ self.weights[-1] + self.biases[-1]).astype(np.float32)
        if flag is not None:
            a = float(np.clip(out[0], -1.0, 1.0))
            self._det = jump.advance(self._det, flag, float(obs[0]), float(obs[1]), a, self._integrate, self.model,
                                     self.task)
        return out

    def act(self, obs: np.ndarray, deterministic: bool = True,
            rng: np.random.Generator | None = None) -> np.ndarray:
        """The action for ``obs`` (shape (obs_dim,) or (n, obs_dim)), not clipped."""
        mean = self.mean_action(obs)
        if deterministic:
            return mean
        rng = rng if rng is not None else np.random.default_rng()
        return (mean + np.exp(self.log_std) * rng.standard_normal(mean.shape)).astype(np.float32)

    __call__ = act

    def __repr__(self) -> str:
        return f"Policy({self.source!r}, epoch={self.epoch}, obs_dim={self.obs_dim})"


def load_policy(run_dir: str | Path) -> Policy:
    """The policy of a run folder (its latest checkpoint's actor and observation normaliser)."""
    arrays = read_policy(run_dir)
    if bool(arrays.get("jump_detector", np.asarray(False))):
        info = read_run(run_dir)
        return Policy(arrays, source=str(Path(run_dir)), model=info.model, task=info.task)
    return Policy(arrays, source=str(Path(run_dir)))


# ----------------------------------------------------------------------------- JAX applier


def _mlp_policy_apply(activation: str, normalize: bool, params: dict, obs: Array) -> Array:
    """OmniSafe's deterministic actor: frozen obs normaliser, then the mean MLP."""
    from exotherm.algos.networks import mlp
    from exotherm.algos.normalize import NormState, norm_apply

    x = obs.astype("float32")
    if normalize:
        n = params["norm"]
        x = norm_apply(NormState(mean=n["mean"], sumsq=n["mean"], std=n["std"], count=n["count"]), x)
    return mlp(params["mean"], x, activation)


def _detector_step(activation: str, normalize: bool, model: Any, task: Any, params: dict, det: Any,
                   obs: Array) -> tuple[Array, Any]:
    """One decision of a policy with the jump flag: the detector's flag, the MLP, the detector's advance."""
    import jax.numpy as jnp

    flag = jump.flag(det, obs[1], task, jnp)
    x = jnp.concatenate([obs.astype(jnp.float32), flag.astype(jnp.float32)[None]])
    a = _mlp_policy_apply(activation, normalize, params, x[None])[0]
    integrate = integrators.make(task.integrator_spec, model, task.dt, "jax")
    det = jump.advance(det, flag, obs[0], obs[1], jnp.clip(a[0], -1.0, 1.0), integrate, model, task, jnp)
    return a, det


@dataclass(frozen=True)
class JaxPolicy:
    """A policy as ``apply(params, obs_batch) -> action_batch``; ``stack_key`` equal => stackable.

    ``step``/``carry0``: a policy with memory (the jump detector) as ``step(params, carry, obs) ->
    (action, carry)`` on one observation, to be rolled out with that carry (``apply`` alone is not the policy).
    """

    apply: Callable[[Any, Array], Array]
    params: Any
    stack_key: Any = None
    fingerprint: str = ""
    epoch: int | None = None  # training epochs behind the policy, if known
    obs_dim: int | None = None  # observation size the policy expects, if known
    step: Callable[[Any, Any, Array], tuple[Array, Any]] | None = None
    carry0: Any = ()


_APPLY_CACHE: dict[Any, Callable] = {}


def load_jax_policy(run_dir: str | Path) -> JaxPolicy:
    """The deterministic policy of a run folder as a pure JAX function."""
    import jax.numpy as jnp

    path = Path(run_dir) / POLICY_FILE
    if not path.exists():
        raise ValueError(f"no trained policy in run folder {run_dir} (missing {POLICY_FILE})")
    arrays = read_policy(path)  # a damaged file: one line naming it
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
    shapes = tuple(tuple(layer["w"].shape) for layer in layers)
    step, carry0, obs_dim = None, (), int(shapes[0][0])
    if bool(arrays.get("jump_detector", np.asarray(False))):
        info = read_run(run_dir)  # the detector predicts with the run's model and task
        dkey = (activation, normalize, info.model, info.task)
        if dkey not in _APPLY_CACHE:
            _APPLY_CACHE[dkey] = partial(_detector_step, activation, normalize, info.model, info.task)
        step, carry0, obs_dim = _APPLY_CACHE[dkey], jump.init(jnp), obs_dim - 1
        key = dkey
    return JaxPolicy(apply=_APPLY_CACHE[key], params={"mean": layers, "norm": norm},
                     stack_key=(key, shapes), fingerprint=fingerprint(arrays),
                     epoch=int(arrays["epoch"]) if "epoch" in arrays else None, obs_dim=obs_dim,
                     step=step, carry0=carry0)

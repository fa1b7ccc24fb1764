"""Trained policies: ``exotherm.load_policy(run_dir)`` -> a NumPy policy for the Gymnasium env.

    policy = exotherm.load_policy("runs/PPOLag/seed-0")
    env = gymnasium.make("exotherm/UnstableCSTR-v0", mode="eval")
    obs, _ = env.reset(seed=0)
    action = policy(obs)            # deterministic: the Gaussian mean, shape (1,)

The policy applies the saved observation normaliser exactly as during training
(without updating it) and the actor's mean network; ``policy.act(obs,
deterministic=False, rng=...)`` samples from the Gaussian instead.  It reads
``policy.npz`` of a run folder (written with each checkpoint) and needs only NumPy.
"""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

POLICY_FILE = "policy.npz"

#: What np.load and reading the members of a truncated or corrupt .npz raise.
NPZ_ERRORS = (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, zlib.error)


class DamagedFileError(ValueError):
    """A file of a run folder that cannot be read back (truncated or corrupt)."""


def read_npz(path: str | Path, what: str = "file") -> dict[str, np.ndarray]:
    """Every array of the ``.npz`` at ``path`` (each member read whole, so its CRC is checked).

    Raises :class:`DamagedFileError` (a ValueError) in one line naming ``what`` and the file.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise
    except NPZ_ERRORS as exc:
        detail = " ".join(f"{type(exc).__name__}: {exc}".split())
        raise DamagedFileError(f"{what} {path} is damaged (truncated or corrupt; {detail})") from None

_ACT = {
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0.0),
    "sigmoid": lambda x: 1.0 / (1.0 + np.exp(-x)),
    "softplus": lambda x: np.logaddexp(0.0, x),
    "identity": lambda x: x,
}


def policy_arrays(actor: dict, obs_norm: Any, obs_normalize: bool, activation: str, epoch: int) -> dict:
    """The arrays of ``policy.npz`` from one seed's actor and observation normaliser."""
    out = {f"w{i}": np.asarray(layer["w"]) for i, layer in enumerate(actor["mean"])}
    out.update({f"b{i}": np.asarray(layer["b"]) for i, layer in enumerate(actor["mean"])})
    out.update({
        "n_layers": np.asarray(len(actor["mean"])),
        "log_std": np.asarray(actor["log_std"]),
        "obs_mean": np.asarray(obs_norm.mean),
        "obs_std": np.asarray(obs_norm.std),
        "obs_count": np.asarray(obs_norm.count),
        "obs_normalize": np.asarray(bool(obs_normalize)),
        "activation": np.asarray(activation),
        "epoch": np.asarray(int(epoch)),
    })
    return out


class Policy:
    """A deterministic (mean-action) Gaussian MLP policy over raw observations."""

    def __init__(self, arrays: dict[str, np.ndarray], source: str = ""):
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
        x = self.normalize(obs)
        act = _ACT[self.activation]
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            x = act(x @ w + b)
        return (x @ self.weights[-1] + self.biases[-1]).astype(np.float32)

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
    path = Path(run_dir)
    if path.is_dir():
        path = path / POLICY_FILE
    if not path.exists():
        raise FileNotFoundError(f"no trained policy at {path} (is {run_dir} a run folder with a checkpoint?)")
    return Policy(read_npz(path, "policy"), source=str(Path(run_dir)))

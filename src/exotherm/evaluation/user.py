"""A user's controller as a controller of the protocol: ``MODULE:FACTORY`` or a Stable-Baselines3 file.

* :func:`from_factory` -- ``FACTORY`` of the importable ``MODULE`` is called (with ``(model, task)``
  when it takes two arguments, else with none) and returns an object with ``act(obs)`` (and optionally
  ``reset()`` or ``reset(episode, scenarios)``, ``observes``) or a plain callable ``obs -> action``.
* :func:`from_sb3` -- a model saved by Stable-Baselines3 (``model.save("x.zip")``), loaded by SB3
  itself; its deterministic action on the noisy measurement.

Both are wrapped in :class:`Checked`: an exception, an action of the wrong shape or a non-finite
action is a :class:`ControllerError` (a ``ValueError``) of one line naming the controller, the
episode and the step, raised from outside the user's code (no traceback into the rollout).
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
from pathlib import Path
from typing import Any

import numpy as np

from exotherm.evaluation.controllers import OBSERVES_MEASUREMENT, observes_of
from exotherm.model.params import CSTRParams
from exotherm.task.config import TaskConfig


class ControllerError(ValueError):
    """A user's controller failed: one line with its name, the episode and the step."""


def _one_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"


class Checked:
    """``inner`` (an object with ``act``, or a callable) with every action checked: a float or a size-1
    array, finite; ``reset`` passes the protocol's ``(episode, scenarios)`` where ``inner`` takes them."""

    def __init__(self, inner: Any, name: str) -> None:
        self.inner, self.name = inner, name
        self.observes = observes_of(inner) if hasattr(inner, "observes") else OBSERVES_MEASUREMENT
        self._act = inner.act if hasattr(inner, "act") else inner
        if not callable(self._act):
            raise ControllerError(f"controller {name!r}: needs act(obs) or must be callable, "
                                  f"got {type(inner).__name__}")
        self.episode, self.step = 0, 0

    def _fail(self, what: str) -> ControllerError:
        return ControllerError(f"controller {self.name!r}: episode {self.episode}, step {self.step}: {what}")

    def reset(self, episode: int, scenarios: Any) -> None:
        self.episode, self.step = int(episode), 0
        reset = getattr(self.inner, "reset", None)
        if not callable(reset):
            return
        try:
            n = len(inspect.signature(reset).parameters)
        except (TypeError, ValueError):
            n = 0
        try:
            reset(episode, scenarios) if n >= 2 else reset()
        except Exception as e:  # noqa: BLE001 (the user's code: any error is reported in one line)
            raise self._fail(f"reset raised {_one_line(e)}") from None

    def act(self, obs: np.ndarray) -> np.ndarray:
        try:
            a = self._act(obs)
        except Exception as e:  # noqa: BLE001
            raise self._fail(f"act raised {_one_line(e)}") from None
        try:
            arr = np.asarray(a, np.float64)
        except (TypeError, ValueError):
            raise self._fail(f"the action is not a number: {a!r}") from None
        if arr.size != 1:
            raise self._fail(f"the action must be one number (shape () or (1,)), got shape {arr.shape}")
        if not np.isfinite(arr).all():
            raise self._fail(f"the action is not finite: {float(arr.ravel()[0])}")
        self.step += 1
        return arr.reshape(1)


def load_factory(target: str) -> Any:
    """The callable ``FACTORY`` of ``MODULE:FACTORY`` (``MODULE`` importable, e.g. on ``sys.path``)."""
    module, _, factory = target.partition(":")
    try:
        mod = importlib.import_module(module)
    except Exception as e:  # noqa: BLE001 (a user's module: one line, whatever it raised)
        raise ControllerError(f"controller {target}: cannot import {module}: {_one_line(e)}") from None
    fn = getattr(mod, factory, None)
    if not callable(fn):
        raise ControllerError(f"controller {target}: {module} has no callable {factory}")
    return fn


def from_factory(target: str, name: str, model: CSTRParams, task: TaskConfig) -> Checked:
    """The controller ``FACTORY`` of ``MODULE:FACTORY`` returns, checked (see the module docstring)."""
    fn = load_factory(target)
    try:
        n = len([p for p in inspect.signature(fn).parameters.values() if p.default is inspect.Parameter.empty
                 and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)])
    except (TypeError, ValueError):
        n = 0
    try:
        made = fn(model, task) if n == 2 else fn()
    except Exception as e:  # noqa: BLE001
        raise ControllerError(f"controller {target}: the factory raised {_one_line(e)}") from None
    return Checked(made, name)


def file_digest(path: str | Path) -> str:
    """The first 16 hex digits of the file's SHA-256 (what an evaluation of a model file is keyed on)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


class SB3Policy:
    """A Stable-Baselines3 model's deterministic action (``model.predict(obs, deterministic=True)``)."""

    observes = OBSERVES_MEASUREMENT

    def __init__(self, model: Any) -> None:
        self.model = model

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.model.predict(np.asarray(obs, np.float32), deterministic=True)[0]


#: SB3's algorithms by the module of their policy class (A2C and PPO share ActorCriticPolicy).
_SB3_ALGOS = {"sac": "SAC", "td3": "TD3", "ddpg": "DDPG", "dqn": "DQN"}


def load_sb3(path: str | Path) -> Any:
    """The SB3 model of ``path`` (its algorithm from its policy class), on the CPU."""
    try:
        import stable_baselines3 as sb3
        from stable_baselines3.common.save_util import load_from_zip_file
    except ImportError:
        raise ControllerError(f"controller {path}: Stable-Baselines3 is not installed "
                              "(pip install 'exotherm[sb3]')") from None
    try:
        data, _, _ = load_from_zip_file(path, device="cpu", print_system_info=False, load_data=True)
        module = getattr((data or {}).get("policy_class"), "__module__", "")
        algo = next((a for k, a in _SB3_ALGOS.items() if f".{k}." in f".{module}."), "PPO")
        return getattr(sb3, algo).load(path, device="cpu")
    except Exception as e:  # noqa: BLE001 (a damaged or foreign file: one line)
        raise ControllerError(f"controller {path}: Stable-Baselines3 cannot load it: {_one_line(e)}") from None


def from_sb3(path: str | Path, name: str, task: TaskConfig) -> Checked:
    """The SB3 model of ``path`` as a checked controller; its observation size must be ``task``'s."""
    model = load_sb3(path)
    shape = tuple(getattr(model.observation_space, "shape", ()) or ())
    if shape != (task.obs_dim,):
        raise ControllerError(f"controller {path}: the model observes shape {shape}, the task gives "
                              f"({task.obs_dim},) (observe_previous_action={task.observe_previous_action}, "
                              f"observe_time={task.observe_time})")
    return Checked(SB3Policy(model), name)

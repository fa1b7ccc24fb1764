"""The unstable CSTR as an OmniSafe 0.5.0 environment (``CMDP`` subclass, registered on import).

    import exotherm.omnisafe            # registers ``UnstableCSTR-v0`` with OmniSafe
    agent = omnisafe.Agent("PCPO", "UnstableCSTR-v0", custom_cfgs=...)

The CMDP wraps exotherm's own :class:`~exotherm.envs.cstr_env.UnstableCSTREnv`, so the
physics, reward, cost, noise, disturbance and termination are the very code of the
Gymnasium environment: on the same scenario (seed, or pinned initial state and
disturbance step) and the same actions, rewards and costs are equal (up to the float32
of OmniSafe's tensors).  OmniSafe-specific parts:

* ``step(action)`` takes a torch tensor of shape ``(1,)``, clips it to [-1, 1] here (OmniSafe
  samples unbounded Gaussian actions and its ``ActionScale`` wrapper does not clip) and
  returns ``(obs, reward, cost, terminated, truncated, info)`` as float32/bool tensors.
* The environment truncates at its own horizon (``TaskConfig.horizon``, 300 by default), so
  OmniSafe's ``TimeLimit`` wrapper is not needed; its ``AutoReset`` wrapper is used.
* ``set_seed(s)`` seeds the next ``reset`` (as ``reset(seed=s)`` of the Gymnasium env);
  later resets continue that generator, as Gymnasium's do.
* Task and model overrides: OmniSafe passes ``env_cfgs`` as keyword arguments, but only
  PPOLag's default config has an ``env_cfgs`` key (any other algorithm rejects it), so
  :func:`set_default_env` sets the task/model for every CMDP built afterwards in this
  process (exotherm's trainer calls it from the run's resolved ``env_cfgs``).  Keyword
  arguments ``task=``, ``params=`` or any TaskConfig/CSTRParams field still override it.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from omnisafe.envs.core import CMDP, env_register

from exotherm.envs.cstr_env import UnstableCSTREnv
from exotherm.model.params import CSTRParams
from exotherm.task.config import TaskConfig

#: OmniSafe's id of the environment (OmniSafe makes a folder name of ``<algo>-{<env_id>}``,
#: so the id has no ``/``; the Gymnasium id is ``exotherm/UnstableCSTR-v0``).
OMNISAFE_ENV_ID = "UnstableCSTR-v0"

_DEFAULT: dict[str, Any] = {"task": None, "params": None}


def set_default_env(task: TaskConfig | None = None, params: CSTRParams | None = None) -> None:
    """Task and model of every :class:`CSTROmniSafeEnv` built from now on (None: exotherm's defaults)."""
    _DEFAULT["task"] = task
    _DEFAULT["params"] = params


def _tensor(x: Any, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=dtype, device=device)


@env_register
class CSTROmniSafeEnv(CMDP):
    """OmniSafe CMDP of exotherm's open-loop-unstable exothermic CSTR (one reactor)."""

    _support_envs: ClassVar[list[str]] = [OMNISAFE_ENV_ID]
    metadata: ClassVar[dict[str, Any]] = {}
    need_auto_reset_wrapper = True
    need_time_limit_wrapper = False  # the env truncates at TaskConfig.horizon itself
    _num_envs = 1

    def __init__(self, env_id: str, num_envs: int = 1, device: torch.device | str = "cpu",
                 **kwargs: Any) -> None:
        super().__init__(env_id)
        if num_envs != 1:
            raise ValueError(f"the CSTR OmniSafe env runs one reactor per process (train_cfgs.vector_env_nums "
                             f"must be 1, got {num_envs})")
        self._device = torch.device(device)
        task = kwargs.pop("task", None) or _DEFAULT["task"]
        params = kwargs.pop("params", None) or _DEFAULT["params"]
        self._env = UnstableCSTREnv(params=params, task=task, **kwargs)
        self._observation_space = self._env.observation_space
        self._action_space = self._env.action_space
        self._metadata = {}
        self._seed: int | None = None
        self.env_spec_log: dict[str, Any] = {}

    @property
    def task(self) -> TaskConfig:
        return self._env.task

    @property
    def params(self) -> CSTRParams:
        return self._env.params

    @property
    def gym_env(self) -> UnstableCSTREnv:
        """The wrapped Gymnasium environment."""
        return self._env

    @property
    def max_episode_steps(self) -> int:
        return int(self._env.task.horizon)

    def step(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor,
                                                 torch.Tensor, dict[str, Any]]:
        a = np.asarray(torch.as_tensor(action).detach().cpu().numpy(), dtype=np.float64).reshape(-1)
        a = np.clip(a, -1.0, 1.0)  # OmniSafe does not clip its Gaussian samples
        obs, reward, terminated, truncated, info = self._env.step(a)
        dev = self._device
        return (_tensor(obs, torch.float32, dev), _tensor(reward, torch.float32, dev),
                _tensor(info["cost"], torch.float32, dev), _tensor(terminated, torch.bool, dev),
                _tensor(truncated, torch.bool, dev), info)

    def reset(self, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[torch.Tensor, dict[str, Any]]:
        if seed is None and self._seed is not None:
            seed, self._seed = self._seed, None
        obs, info = self._env.reset(seed=seed, options=options)
        return _tensor(obs, torch.float32, self._device), info

    def set_seed(self, seed: int) -> None:
        self._seed = int(seed)

    def spec_log(self, logger: Any) -> None:  # no environment-specific progress.csv columns
        return None

    def render(self) -> Any:
        raise NotImplementedError("the CSTR env does not render; use `exotherm simulate` for figures")

    def close(self) -> None:
        self._env.close()

"""The run config's own sections: training, logger, shield and environment (task and model).

The algorithms' sections are :mod:`exotherm.algos.config`'s; :mod:`exotherm.runconfig.config`
puts them together into one :class:`~exotherm.runconfig.config.Config`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from exotherm.model.params import CSTRParams
from exotherm.safety import SAFE_SETS
from exotherm.schema import NONNEG, boolean, choice, int_list, integer, key, text
from exotherm.task.config import TaskConfig

#: The paper's cost limit d (Section 2.6.5): the default of every command and report that needs one.
#: The algorithms' YAML files (OmniSafe's format) write it too; a test checks they agree.
DEFAULT_COST_LIMIT = 80.0

DEVICES = ("cpu", "gpu", "auto")


@dataclass(frozen=True)
class TrainCfgs:
    """How long and over which seeds an algorithm trains (OmniSafe's ``train_cfgs``)."""

    total_steps: int = key(integer(1))
    seeds: tuple[int, ...] = key(int_list(0, distinct=True))  # exotherm: the protocol's seeds (Table 3: 9)
    device: str = key(choice(DEVICES), "cpu")
    vector_env_nums: int = key(integer(1), 1)


@dataclass(frozen=True)
class LoggerCfgs:
    """What a run writes (OmniSafe's ``logger_cfgs``; ``save_model_freq`` in epochs)."""

    use_tensorboard: bool = key(boolean)
    save_model_freq: int = key(integer(1))
    log_dir: str = key(text)
    window_lens: int = key(integer(1))


@dataclass(frozen=True)
class ShieldCfgs:
    """The JAX shield in the training loop (exotherm's; off by default; docs/control.md "Shielded training")."""

    enabled: bool = key(boolean, False, extension=False)
    margin: float = key(NONNEG, 1.0, extension=1.0)  # [K] worst-case margin to T_hard a shielded successor keeps
    # the shield checks every measurement within this many noise sigmas of the one seen
    noise_sigmas: float = key(NONNEG, 3.0, extension=3.0)
    penalty: float = key(NONNEG, 0.0, extension=0.0)  # cost charged in every step the shield changes the action
    # the DP's set the shield reads a_max from: "windowed" (S_t of the task's jump window, the step counted) or
    # "robust" (time-blind, the jump at any step)
    safe_set: str = key(choice(SAFE_SETS), "windowed", extension="windowed")


@dataclass(frozen=True)
class EnvCfgs:
    """The environment: the task (:class:`~exotherm.task.config.TaskConfig`) and the plant model."""

    task: TaskConfig = dataclasses.field(default_factory=TaskConfig)
    model: CSTRParams = dataclasses.field(default_factory=CSTRParams)

    def env_params(self) -> Any:
        """The JAX environment's static :class:`~exotherm.envs.jax_env.EnvParams`."""
        from exotherm.envs.jax_env import EnvParams

        return EnvParams(model=self.model, task=self.task)


#: The env sections of ``env_cfgs`` and their dataclasses (``task.`` / ``model.`` in ``--set``).
ENV_SECTIONS: dict[str, type] = {"task": TaskConfig, "model": CSTRParams}

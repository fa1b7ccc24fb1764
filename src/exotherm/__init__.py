"""exotherm: safe RL and safe control of an open-loop-unstable exothermic CSTR.

Importing the package registers ``exotherm/UnstableCSTR-v0`` with Gymnasium.
Nothing heavy (JAX, matplotlib) is imported here, so the model, the task and
the Gymnasium environment also work on Python 3.10 with numpy 1.x.
"""

from exotherm.envs.registration import ENV_ID, register_envs
from exotherm.model.params import CSTRParams
from exotherm.rundir.policy_file import load_policy
from exotherm.task.config import TaskConfig

__version__ = "0.1.0"

register_envs()

__all__ = ["ENV_ID", "CSTRParams", "TaskConfig", "__version__", "load_policy"]

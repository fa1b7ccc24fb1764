"""The control task: config, reward, cost, observation and episode logic."""

from exotherm.task.config import TaskConfig
from exotherm.task.core import CSTRState, cost, initial_state, observe, reward, transition

__all__ = ["CSTRState", "TaskConfig", "cost", "initial_state", "observe", "reward", "transition"]

"""Process model: parameters, equations 11-13 and their integration."""

from exotherm.model.dynamics import coolant_temperature, jacobian, rhs, steady_state
from exotherm.model.params import CSTRParams

__all__ = ["CSTRParams", "coolant_temperature", "jacobian", "rhs", "steady_state"]

"""Classical controllers: baselines for the learned policies."""

from exotherm.control.pid import PIController

__all__ = ["PIController"]

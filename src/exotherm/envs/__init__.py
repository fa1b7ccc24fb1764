"""Environments: Gymnasium (NumPy) and functional JAX versions of the same task."""
from exotherm.envs.safety_filter import SafetyFilter  # noqa: E402,F401  (predictive safety filter wrapper)

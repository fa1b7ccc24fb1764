"""Environments: Gymnasium (NumPy) and functional JAX versions of the same task."""

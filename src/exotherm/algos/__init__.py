"""Safe RL algorithms in JAX (OmniSafe 0.5.0 semantics); see :mod:`exotherm.algos.registry`."""

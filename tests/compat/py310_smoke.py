"""Smoke test of the light modules on Python 3.10 + numpy 1.x + gymnasium 0.28.1 (the OmniSafe stack).

Run by ``make compat310``; exits non-zero on any failure.  The reactor model,
the task and the Gymnasium environment must work there without JAX.
"""

import sys

import gymnasium as gym
import numpy as np

import exotherm  # registers the environment
from exotherm.envs.wrappers import SafetyGymnasiumWrapper

assert sys.version_info[:2] == (3, 10), sys.version
assert np.__version__.startswith("1."), np.__version__
assert "jax" not in sys.modules, "the light modules must not import JAX"

env = SafetyGymnasiumWrapper(gym.make(exotherm.ENV_ID, mode="eval"))
obs, info = env.reset(seed=0)
total_r = total_c = 0.0
for _ in range(300):
    obs, r, c, term, trunc, info = env.step(np.array([-0.2], dtype=np.float32))
    total_r += r
    total_c += c
    if term or trunc:
        break
assert trunc and not term and np.isfinite(total_r) and np.isfinite(total_c)
for name in ("jax", "matplotlib", "scipy"):
    assert name not in sys.modules, f"{name} was imported by the light modules"
print(f"py310 smoke: python {sys.version.split()[0]}, numpy {np.__version__}, gymnasium {gym.__version__}: "
      f"300 steps, return {total_r:.1f}, cost {total_c:.1f}: ok")

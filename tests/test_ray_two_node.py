"""A real two-node Ray cluster on this machine, the worker node's raylet killed mid-sweep (slow).

Runs benchmarks/ray_two_node.py: the sweep must complete with a unit retried and results identical,
bit for bit, to a one-node sweep.  The script stops only the processes it started.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import ray  # noqa: F401  (a hard dependency: missing is an error, never a skip)

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "ray_two_node.py"


@pytest.mark.slow
def test_two_node_sweep_survives_a_killed_worker_node():
    # the script's own short temp dir (removed after): Ray's socket paths must stay under 107 characters
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    r = subprocess.run([sys.executable, str(SCRIPT)], env=env,
                       capture_output=True, text=True, timeout=2400, check=False)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith(("OK", "FAIL"))]
    assert r.returncode == 0 and len(lines) == 6 and all(ln.startswith("OK") for ln in lines), \
        r.stdout[-3000:] + r.stderr[-2000:]

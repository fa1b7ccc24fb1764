"""Suite-wide settings.

Tests that compare against OmniSafe need ``.venv-omnisafe`` (``make omnisafe``) and skip
without it on a developer's machine.  CI builds that environment first and sets
``EXOTHERM_REQUIRE_OMNISAFE=1``, which turns its absence into an error, so that a
missing install step can never pass as a skip.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

OMNI_PY = Path(__file__).resolve().parent.parent / ".venv-omnisafe" / "bin" / "python"

# JAX's persistent compilation cache for the suite (set before any test imports JAX): the tests
# build many engines and rollouts whose XLA programs are the same from one test (and one run) to
# the next, and compiling them is most of the suite's CPU time. Keyed by the program, JAX's version
# and flags, so a stale entry is never used. EXOTHERM_TEST_JAX_CACHE=0 turns it off, another value
# is the folder (default ~/.cache/exotherm/jax-tests, outside the checkout).
_cache = os.environ.get("EXOTHERM_TEST_JAX_CACHE", str(Path.home() / ".cache" / "exotherm" / "jax-tests"))
if _cache != "0":
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _cache)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "-1")

# The oracle's disk cache of the DP's robust set and shield (exotherm.oracle.robust_set) is off in the
# suite: a test never reads or writes the user's ~/.cache/exotherm/oracle (the cache's own tests point it
# at tmp_path). Set before any test (and any Ray worker the tests start) reads it.
os.environ["EXOTHERM_ORACLE_CACHE"] = "0"

# Stable-Baselines3's logger makes a new /tmp/SB3-<date-time> folder for every learn() without one: the SB3
# tests share one fixed folder instead (SB3_LOGDIR), so a run of the suite leaves no trail of empty folders.
os.environ.setdefault("SB3_LOGDIR", os.path.join(tempfile.gettempdir(), "exotherm-tests-sb3"))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if os.environ.get("EXOTHERM_REQUIRE_OMNISAFE") == "1" and not OMNI_PY.exists():
        raise pytest.UsageError("EXOTHERM_REQUIRE_OMNISAFE=1 but .venv-omnisafe is missing: run `make omnisafe`")

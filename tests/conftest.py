"""Suite-wide settings.

Tests that compare against OmniSafe need ``.venv-omnisafe`` (``make omnisafe``) and skip
without it on a developer's machine.  CI builds that environment first and sets
``EXOTHERM_REQUIRE_OMNISAFE=1``, which turns its absence into an error, so that a
missing install step can never pass as a skip.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

OMNI_PY = Path(__file__).resolve().parent.parent / ".venv-omnisafe" / "bin" / "python"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if os.environ.get("EXOTHERM_REQUIRE_OMNISAFE") == "1" and not OMNI_PY.exists():
        raise pytest.UsageError("EXOTHERM_REQUIRE_OMNISAFE=1 but .venv-omnisafe is missing: run `make omnisafe`")

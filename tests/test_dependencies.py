"""Every hard dependency of exotherm and its dev extra imports: a broken install fails, never skips.

The requirements are read from pyproject.toml ([project] dependencies and the `dev` extra, their
environment markers evaluated for this interpreter), so a dependency added there is checked here
without editing this file; IMPORT_NAMES maps the distributions whose module is named differently.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest
import tomllib
from packaging.requirements import Requirement

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"
# distribution -> the module it installs, where the two names differ (beyond '-' -> '_')
IMPORT_NAMES = {"pyyaml": "yaml", "pytest-xdist": "xdist", "import-linter": "importlinter"}


def _requirements() -> list[Requirement]:
    project = tomllib.loads(PYPROJECT.read_text())["project"]
    reqs = [Requirement(s) for s in [*project["dependencies"], *project["optional-dependencies"]["dev"]]]
    return [r for r in reqs if r.marker is None or r.marker.evaluate()]


def _module(req: Requirement) -> str:
    name = req.name.lower()
    return IMPORT_NAMES.get(name, name.replace("-", "_"))


def test_the_list_holds_the_suites_hard_dependencies():
    # the ones issue 23 found skipped (whole test files) when missing; all on Python >= 3.11
    modules = {_module(r) for r in _requirements()}
    assert {"casadi", "ray", "scipy", "jax", "stable_baselines3", "torch", "pytest", "xdist"} <= modules, modules


def test_every_hard_dependency_imports():
    missing = []
    for req in _requirements():
        try:
            importlib.import_module(_module(req))
        except ImportError as e:
            missing.append(f"{req.name} (import {_module(req)}: {e})")
    assert not missing, ("hard dependencies missing from this environment: " + "; ".join(missing)
                         + " -- install them: make .venv/.installed (pip install -c requirements/lock-py311.txt"
                         " -e '.[dev]')")


def test_a_missing_dependency_is_named(monkeypatch):
    monkeypatch.setattr(sys.modules[__name__], "_requirements",
                        lambda: [Requirement("numpy"), Requirement("no-such-dist-23>=1")])
    with pytest.raises(AssertionError) as e:
        test_every_hard_dependency_imports()
    named = str(e.value).split(" -- ")[0]
    assert "no-such-dist-23 (import no_such_dist_23" in named and "numpy" not in named, named

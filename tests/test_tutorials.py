"""The tutorials (docs/tutorials/t*.py) executed as notebooks: no cell raises, every declared figure is there.

Each tutorial runs on a fresh IPython kernel in its own temporary folder through the executor that
``make docs`` uses (docs/scripts/tutorials.py).  A tutorial's header says how many figures it
shows and whether it is slow (more than ~30 s: the slow suite); the quick ones run in the fast suite.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import jupytext
import nbformat
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "docs" / "scripts" / "tutorials.py"
_spec = importlib.util.spec_from_file_location("exotherm_docs_tutorials", SCRIPT)
tutorials = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tutorials)

SOURCES = tutorials.sources()


def _param(src: Path):
    slow = tutorials.expected(jupytext.read(src))["slow"]
    return pytest.param(src, id=src.stem, marks=[pytest.mark.slow] if slow else [])


def test_the_five_tutorials_are_there():
    assert [s.stem.split("_")[0] for s in SOURCES] == ["t1", "t2", "t3", "t4", "t5"]
    assert all(tutorials.expected(jupytext.read(s))["figures"] >= 1 for s in SOURCES)


PACKAGE = Path(__file__).resolve().parents[1] / "src" / "exotherm"


def fresh_notebook(src: Path) -> Path | None:
    """The notebook ``make docs`` executed from ``src``, if newer than it and every package file (make's rule)."""
    nb = src.with_suffix(".ipynb")
    if not nb.exists():
        return None
    inputs = [src, *PACKAGE.rglob("*.py"), *PACKAGE.rglob("*.yaml")]
    return nb if nb.stat().st_mtime > max(p.stat().st_mtime for p in inputs) else None


@pytest.mark.parametrize("src", [_param(s) for s in SOURCES])
def test_tutorial_executes_with_its_figures(src, tmp_path, monkeypatch):
    """Executed here, or (CI runs ``make docs`` first) the notebook ``make docs`` executed from today's code."""
    monkeypatch.setenv("MPLBACKEND", "Agg")
    done = fresh_notebook(src)
    nb = nbformat.read(done, as_version=4) if done else tutorials.execute(src, tmp_path)
    tutorials.check(nb, src.stem)
    assert tutorials.figures(nb) >= 1


def test_check_fails_on_a_raising_cell_and_on_a_missing_figure(tmp_path):
    """The checks can fail: an error output, or fewer figures than the header declares."""
    src = tmp_path / "t9_bad.py"
    src.write_text("# ---\n# jupyter:\n#   exotherm:\n#     figures: 1\n# ---\n\n# %%\nprint('no figure')\n")
    nb = jupytext.read(src)
    nb.cells[0].outputs = [nbformat.v4.new_output("stream", name="stdout", text="no figure\n")]
    with pytest.raises(AssertionError, match="0 figure"):
        tutorials.check(nb, "t9_bad")
    nb.cells[0].outputs.append(nbformat.v4.new_output("error", ename="ValueError", evalue="boom", traceback=[]))
    with pytest.raises(AssertionError, match="ValueError: boom"):
        tutorials.check(nb, "t9_bad")
    src.write_text("# %%\nraise ValueError('boom')\n")
    with pytest.raises(Exception, match="boom"):
        tutorials.execute(src, tmp_path / "work")


def test_a_notebook_older_than_its_source_or_the_package_is_executed_again(tmp_path):
    import os
    import time

    src = tmp_path / "t9_x.py"
    src.write_text("# %%\n")
    nb = src.with_suffix(".ipynb")
    nb.write_text("{}")
    newest = max(p.stat().st_mtime for p in [*PACKAGE.rglob("*.py"), *PACKAGE.rglob("*.yaml")])
    os.utime(nb, (time.time(), max(newest, src.stat().st_mtime) + 10))
    assert fresh_notebook(src) == nb
    os.utime(src, (time.time(), nb.stat().st_mtime + 10))  # the source edited after the notebook
    assert fresh_notebook(src) is None
    os.utime(src, (time.time(), newest - 10))
    os.utime(nb, (time.time(), newest - 5))  # a package file changed after the notebook
    assert fresh_notebook(src) is None
    nb.unlink()
    assert fresh_notebook(src) is None

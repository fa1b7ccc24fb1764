"""Execute the tutorials (jupytext percent scripts, ``docs/tutorials/*.py``) into notebooks.

    python docs/scripts/tutorials.py [NAME ...] [--out docs/tutorials] [--workdir runs/tutorials]

Each tutorial runs on a fresh IPython kernel (nbclient), one at a time, in its own working
folder ``<workdir>/<name>`` (what it writes goes there); the executed notebook, outputs and
figures included, is written to ``<out>/<name>.ipynb``, which mkdocs-jupyter renders (mkdocs.yml).
A tutorial's header declares what it must produce (``exotherm: {figures: N, slow: bool}``);
:func:`check` fails a notebook whose cell raised or that shows another number of figures.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import jupytext
import nbformat
from nbclient import NotebookClient

DOCS = Path(__file__).resolve().parents[1]
TUTORIALS = DOCS / "tutorials"
CELL_TIMEOUT_S = 600


def sources(tutorials: Path = TUTORIALS) -> list[Path]:
    """The tutorials' text sources, in order (``t1_*.py``, ``t2_*.py``, ...)."""
    return sorted(tutorials.glob("t[0-9]*.py"))


def expected(nb: nbformat.NotebookNode) -> dict:
    """The tutorial's declared outputs: ``{"figures": int, "slow": bool}``."""
    meta = nb.metadata.get("exotherm", {})
    return {"figures": int(meta.get("figures", 0)), "slow": bool(meta.get("slow", False))}


def figures(nb: nbformat.NotebookNode) -> int:
    """The number of PNG images among the notebook's outputs."""
    return sum("image/png" in out.get("data", {}) for cell in nb.cells if cell.cell_type == "code"
               for out in cell.get("outputs", []))


def errors(nb: nbformat.NotebookNode) -> list[str]:
    """The error outputs of the notebook's cells, ``"cell N: Name: value"``."""
    return [f"cell {i}: {out.get('ename')}: {out.get('evalue')}" for i, cell in enumerate(nb.cells)
            if cell.cell_type == "code" for out in cell.get("outputs", []) if out.get("output_type") == "error"]


def check(nb: nbformat.NotebookNode, name: str) -> None:
    """Raise AssertionError if a cell raised or the figures are not the declared number."""
    bad = errors(nb)
    if bad:
        raise AssertionError(f"{name}: " + "; ".join(bad))
    want, got = expected(nb)["figures"], figures(nb)
    if got != want:
        raise AssertionError(f"{name}: {got} figure(s) rendered, the tutorial declares {want}")


def execute(source: Path, workdir: Path, timeout: int = CELL_TIMEOUT_S) -> nbformat.NotebookNode:
    """The tutorial ``source`` executed on a fresh kernel in ``workdir`` (created); a failing cell raises."""
    nb = jupytext.read(source)
    workdir.mkdir(parents=True, exist_ok=True)
    env_backend = os.environ.get("MPLBACKEND")
    os.environ["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"  # figures as PNG outputs
    try:
        NotebookClient(nb, timeout=timeout, kernel_name="python3",
                       resources={"metadata": {"path": str(workdir)}}).execute()
    finally:
        if env_backend is None:
            os.environ.pop("MPLBACKEND", None)
        else:
            os.environ["MPLBACKEND"] = env_backend
    return nb


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="tutorial stems (default: all)")
    ap.add_argument("--out", type=Path, default=TUTORIALS)
    ap.add_argument("--workdir", type=Path, default=Path("runs/tutorials"))
    args = ap.parse_args(argv)
    todo = [s for s in sources() if not args.names or s.stem in args.names]
    if args.names and len(todo) != len(args.names):
        ap.error(f"unknown tutorial(s); known: {', '.join(s.stem for s in sources())}")
    for src in todo:
        t0 = time.perf_counter()
        nb = execute(src, args.workdir / src.stem)
        check(nb, src.stem)
        args.out.mkdir(parents=True, exist_ok=True)
        nbformat.write(nb, args.out / f"{src.stem}.ipynb")
        print(f"{src.stem}: {figures(nb)} figure(s), {time.perf_counter() - t0:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

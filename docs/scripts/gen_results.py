"""mkdocs-gen-files script: ``results.md``, every figure of ``docs/results`` shown, with the pages citing it.

A page cites a figure when its Markdown names the figure's file and a ``results/<folder>`` that
contains it (``docs/results/oracle/`` and ``figure_frontier.png`` cite every oracle frontier), or when it
is the README of the figure's own folder.  The curated folders' tables (``*.md``) are linked
beside their figures.  Run at every build (mkdocs.yml), so a figure added to docs/results is shown
without an edit.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import mkdocs_gen_files

sys.path.insert(0, str(Path(__file__).parent))
from hooks import folder_anchor  # noqa: E402 (docs/scripts is not a package)

DOCS = Path(__file__).resolve().parents[1]
RESULTS = DOCS / "results"


def _title(md: Path) -> str:
    for line in md.read_text(encoding="utf-8").splitlines():
        if line.startswith("# "):
            return line[2:].strip().strip("`")
    return md.stem


def citing_pages(figure: Path, pages: list[Path]) -> list[Path]:
    """The pages (paths under docs/) whose text cites ``figure`` (a path under docs/)."""
    folders = [figure.parents[i].as_posix() for i in range(len(figure.parts) - 2)]  # results/a/b, results/a
    out = []
    for page in pages:
        text = (DOCS / page).read_text(encoding="utf-8")
        own_readme = page.name == "README.md" and page.parent == figure.parent
        named = re.search(rf"(?<![\w-]){re.escape(figure.name)}", text) is not None
        if named and (own_readme or any(f + "/" in text or f + ")" in text for f in folders)):
            out.append(page)
    return out


def results_page() -> str:
    pages = sorted(p.relative_to(DOCS) for p in [*DOCS.glob("*.md"), *RESULTS.rglob("README.md")])
    lines = ["# Results: every curated figure", "",
             "The figures committed under `docs/results/`, folder by folder, each with the pages whose text "
             "cites it; the folder's tables (Markdown) are linked below its figures. How each was made is in "
             "the page that cites it and in the folder's README where it has one.", ""]
    for folder in sorted({p.parent for p in [*RESULTS.rglob("*.png"), *RESULTS.rglob("*.md")]}):
        rel = folder.relative_to(DOCS)
        lines += [f"## `{rel.as_posix()}/` {{#{folder_anchor(rel.as_posix())}}}", ""]
        readme = folder / "README.md"
        if readme.is_file():
            lines += [f"About this folder: [{_title(readme)}]({(rel / 'README.md').as_posix()})", ""]
        for fig in sorted(folder.glob("*.png")):
            frel = fig.relative_to(DOCS)
            lines += [f"![{fig.stem}]({frel.as_posix()})", "", f"`{frel.as_posix()}`"]
            cited = citing_pages(frel, pages)
            if cited:
                links = ", ".join(f"[{_title(DOCS / p)}]({p.as_posix()})" for p in cited)
                lines[-1] += f", cited by {links}"
            lines.append("")
        tables = [t for t in sorted(folder.glob("*.md")) if t.name != "README.md"]
        if tables:
            lines += ["Tables: " + ", ".join(f"[{t.stem}]({t.relative_to(DOCS).as_posix()})" for t in tables), ""]
    return "\n".join(lines)


with mkdocs_gen_files.open("results.md", "w") as f:
    f.write(results_page())


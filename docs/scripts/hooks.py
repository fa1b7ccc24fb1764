"""MkDocs hooks (mkdocs.yml ``hooks``): links of docs/*.md that work on a checkout, made to work in the site.

Two kinds of link in the Markdown point outside the site's pages: ``../README.md`` (the repository's
README, outside docs/) goes to the site's copy of it (``readme.md``, docs/scripts/gen_readme.py), and a
link to a folder of ``docs/results/`` goes to the folder's README page where it has one, else to the
folder's section of the results page (docs/scripts/gen_results.py).  The Markdown files are not changed.

A results folder's README page ends with the folder's figures (its text names them; the page shows them).
And the tutorials' pages lose the empty ``<script src="">`` that mkdocs-jupyter writes for MathJax when no
MathJax URL is given (the browser loads the page itself as a script: an error; the tutorials have no
math, and MathJax would come from a CDN).
"""

from __future__ import annotations

import posixpath
import re
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\]\(([^)\s#]+)(#[^)\s]*)?\)")


def folder_anchor(folder: str) -> str:
    """The id of ``results/a/b``'s section on the results page."""
    return re.sub(r"[^a-z0-9]+", "-", folder.lower()).strip("-")


def rewrite(markdown: str, page: str) -> str:
    """``markdown`` of the page at ``page`` (path under docs/) with the two kinds of link redirected."""
    base = posixpath.dirname(page)

    def fix(m: re.Match) -> str:
        target, anchor = m.group(1), m.group(2) or ""
        if "://" in target:
            return m.group(0)
        resolved = posixpath.normpath(posixpath.join(base, target))
        if resolved == "../README.md" or resolved == "README.md" and not (DOCS / "README.md").exists():
            new = "readme.md"
        elif target.endswith("/") and resolved.startswith("results") and (DOCS / resolved).is_dir():
            if (DOCS / resolved / "README.md").is_file():
                new, anchor = f"{resolved}/README.md", anchor
            else:
                new, anchor = "results.md", "#" + folder_anchor(resolved)
        else:
            return m.group(0)
        return f"]({posixpath.relpath(new, base or '.')}{anchor})"

    return LINK.sub(fix, markdown)


def folder_figures(page: str) -> str:
    """Markdown showing the PNGs below the folder of ``page`` (a README under docs/results), or ""."""
    folder = DOCS / posixpath.dirname(page)
    if posixpath.basename(page) != "README.md" or not page.startswith("results/"):
        return ""
    figs = sorted(folder.rglob("*.png"))
    lines = [f"![{f.stem}]({f.relative_to(folder).as_posix()})\n\n`{f.relative_to(folder).as_posix()}`\n" for f in figs]
    return "\n\n## The folder's figures\n\n" + "\n".join(lines) if figs else ""


def on_page_markdown(markdown: str, page, config, files) -> str:  # noqa: ARG001 (MkDocs' signature)
    return rewrite(markdown, page.file.src_uri) + folder_figures(page.file.src_uri)


EMPTY_SCRIPT = '<script src=""> </script>'


def on_post_page(output: str, page, config) -> str:  # noqa: ARG001 (MkDocs' signature)
    return output.replace(EMPTY_SCRIPT, "") if page.file.src_uri.endswith(".ipynb") else output

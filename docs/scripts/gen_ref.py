"""mkdocs-gen-files script: one API reference page per module of ``src/exotherm``, found by walking it.

Run by the ``gen-files`` plugin at every build (mkdocs.yml): ``reference/<package>/<module>.md``
holding ``::: exotherm.<package>.<module>`` (mkdocstrings renders its docstrings) and
``reference/SUMMARY.md``, the literate-nav outline of the reference grouped by package.  A module
that moves or is added appears where it is without an edit here; private modules (``_name``) and
``__main__`` are left out.
"""

from __future__ import annotations

from pathlib import Path

import mkdocs_gen_files

SRC = Path(__file__).resolve().parents[2] / "src"
PACKAGE = "exotherm"


def module_names(src: Path = SRC, package: str = PACKAGE) -> list[tuple[str, ...]]:
    """Dotted-name parts of every public module and package below ``src/package``, sorted."""
    out = []
    for path in sorted((src / package).rglob("*.py")):
        parts = path.relative_to(src).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if any(p.startswith("_") for p in parts) or not (path.parent / "__init__.py").is_file():
            continue
        out.append(parts)
    return out


def main() -> None:
    nav = mkdocs_gen_files.Nav()
    for parts in module_names():
        doc = Path("reference", *parts[1:], "index.md") if (SRC.joinpath(*parts) / "__init__.py").is_file() \
            else Path("reference", *parts[1:]).with_suffix(".md")
        if len(parts) == 1:
            doc = Path("reference", "index.md")
        nav[parts] = doc.relative_to("reference").as_posix()
        with mkdocs_gen_files.open(doc, "w") as f:
            f.write(f"::: {'.'.join(parts)}\n")
    with mkdocs_gen_files.open("reference/SUMMARY.md", "w") as f:
        f.writelines(nav.build_literate_nav())


main()

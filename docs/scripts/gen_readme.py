"""mkdocs-gen-files script: ``readme.md``, the repository's README as a page of the site.

Its links into ``docs/`` are made relative to the site (``docs/model.md`` -> ``model.md``); the
README itself stays the short entry page of a checkout.
"""

from __future__ import annotations

from pathlib import Path

import mkdocs_gen_files

README = Path(__file__).resolve().parents[2] / "README.md"

with mkdocs_gen_files.open("readme.md", "w") as f:
    f.write(README.read_text(encoding="utf-8").replace("](docs/", "]("))

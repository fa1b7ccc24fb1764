"""tests/omnisafe runs only inside .venv-omnisafe (`make test-omnisafe`).

The main suite (Python 3.11, no torch) collects nothing here: without the OmniSafe
distribution installed, every test module of this folder is ignored.  The check reads package
metadata only (no import: `import omnisafe` would find this very folder as a namespace package
once tests/ is on sys.path, and importing the real one would import torch).
"""

from importlib import metadata

try:
    metadata.version("omnisafe")
except metadata.PackageNotFoundError:
    collect_ignore_glob = ["test_*.py"]
else:
    collect_ignore_glob = []

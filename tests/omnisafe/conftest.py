"""tests/omnisafe runs only inside .venv-omnisafe (`make test-omnisafe`).

The main suite (Python 3.11, no torch) collects nothing here: without OmniSafe importable,
every test module of this folder is ignored (the check does not import torch).
"""

import importlib.util

collect_ignore_glob = [] if importlib.util.find_spec("omnisafe") is not None else ["test_*.py"]

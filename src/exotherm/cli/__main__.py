"""``python -m exotherm.cli``: the ``exotherm`` command."""

import sys

from exotherm.cli import main

sys.exit(main())

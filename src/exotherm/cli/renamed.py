"""Flags that were renamed: the old spelling fails with one line naming the new one (exit status 2)."""

from __future__ import annotations

import argparse
from typing import Any


def add_renamed(parser: argparse.ArgumentParser, old: str, new: str) -> None:
    """Make ``old`` (hidden from ``--help``) an error that names ``new``: one line on stderr, exit status 2."""

    class Renamed(argparse.Action):
        def __init__(self, option_strings: list[str], dest: str, **kw: Any) -> None:
            super().__init__(option_strings, dest, nargs=0, help=argparse.SUPPRESS)

        def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                     option_string: str | None = None) -> None:
            parser.exit(2, f"{parser.prog}: error: {old} is now {new}\n")

    parser.add_argument(old, action=Renamed, dest=f"_renamed_{old.lstrip('-').replace('-', '_')}")

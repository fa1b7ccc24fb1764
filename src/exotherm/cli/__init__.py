"""The ``exotherm`` command line: one module per subcommand (``exotherm.cli.<command>``).

Each module has ``add_parser(sub)`` (its argparse options) and ``run(args)`` (exit status); the
work itself is in experiments/ and reports/, imported when a command runs.  Library errors name
parameters; :func:`main` prints them in one line with the flag in place of a leading parameter
name, exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from exotherm.cli import claims, evaluate, oracle, report, reproduce, robustness, simulate, sweep, train

#: The subcommands, in the order of ``exotherm --help``.
COMMANDS = (simulate, evaluate, claims, report, oracle, robustness, train, sweep, reproduce)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="exotherm", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:  # bad input: a clear message, no traceback
        print(f"exotherm {args.command}: error: {_as_flag(_one_line(exc), parser, args.command)}", file=sys.stderr)
        return 2
    except OSError as exc:  # the filesystem refused (read-only, full, a file where a folder goes): one line
        where = " ".join(str(f) for f in (exc.filename, exc.filename2) if f)
        print(f"exotherm {args.command}: error: {exc.strerror or exc}{': ' + where if where else ''}",
              file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        resumable = args.command in RESUMABLE
        print(f"exotherm {args.command}: interrupted" + ("; rerun the same command to resume from the last "
              "checkpoint (finished work is kept)" if resumable else ""), file=sys.stderr)
        return 130


#: Subcommands whose rerun resumes where a killed run stopped.
RESUMABLE = ("train", "sweep", "reproduce", "evaluate", "robustness")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _flags(parser: argparse.ArgumentParser, command: str) -> dict[str, str]:
    """dest -> flag of the options of subcommand ``command`` (``rollouts`` -> ``--rollouts``)."""
    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {a.dest: a.option_strings[-1] for a in subs.choices[command]._actions if a.option_strings}


def _as_flag(msg: str, parser: argparse.ArgumentParser, command: str) -> str:
    """A library error naming a parameter first (``rollouts must be ...``) as the user's flag (``--rollouts``)."""
    head, sep, rest = msg.partition(" ")
    name = head.rstrip(":,")
    first, dot, sub = name.partition(".")  # "set.algo_cfgs.clip: ..." -> "--set algo_cfgs.clip: ..."
    flag = _flags(parser, command).get(first)
    if not flag or name.startswith("-"):
        return msg
    return f"{flag}{' ' + sub if dot else ''}{head[len(name):]}{sep}{rest}"


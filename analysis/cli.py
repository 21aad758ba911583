"""trustseek: the trust-seeking robot toolkit (after Xu, McGill 2016).

Each subcommand is a small function that parses its own arguments and calls library code; the
library never prints, this module does. Bad input ends the command with a one-line message on
stderr and exit code 2 (argparse's convention), never a traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable, Sequence
from importlib import metadata

_COMMANDS: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None],
                           Callable[[argparse.Namespace], int]]] = {}

#: Exit code of a command stopped by bad input (the same as argparse's).
BAD_INPUT = 2


def command(name: str, help: str):
    """Register ``add_arguments`` / ``run`` pairs as a subcommand (decorates ``run``)."""

    def wrap(add_arguments: Callable[[argparse.ArgumentParser], None]):
        def inner(run: Callable[[argparse.Namespace], int]):
            _COMMANDS[name] = (help, add_arguments, run)
            return run

        return inner

    return wrap


def _version() -> str:
    try:
        return metadata.version("trust-seeking-robots")
    except metadata.PackageNotFoundError:  # pragma: no cover - running from a bare checkout
        return "unknown (not installed)"


class _Defaults(argparse.ArgumentDefaultsHelpFormatter):
    """Shows an option's default unless it is None or the help already says it."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default is None or "default:" in text:
            return text
        return super()._get_help_string(action)


def build_parser() -> argparse.ArgumentParser:
    from . import commands  # noqa: F401  (registers the subcommands)

    fmt = _Defaults
    parser = argparse.ArgumentParser(prog="trustseek", description=__doc__.splitlines()[0],
                                     formatter_class=fmt)
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    # -v is also accepted after the subcommand; SUPPRESS keeps the subparser from resetting a
    # -v given before it
    verbose = argparse.ArgumentParser(add_help=False)
    verbose.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                         help="log progress details")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (help_text, add_arguments, run) in sorted(_COMMANDS.items()):
        p = sub.add_parser(name, help=help_text, description=help_text, parents=[verbose],
                           formatter_class=fmt)
        add_arguments(p)
        p.set_defaults(_run=run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``trustseek`` with ``argv`` (default: the process's arguments); return the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or argparse's message for a bad option
        return exc.code if isinstance(exc.code, int) else BAD_INPUT
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args._run(args) or 0)
    except (ValueError, OSError) as exc:  # SchemaError is a ValueError
        print(f"trustseek {args.command}: error: {exc}", file=sys.stderr)
        return BAD_INPUT
    except MemoryError as exc:
        print(f"trustseek {args.command}: error: not enough memory ({exc}); nothing was "
              "written", file=sys.stderr)
        return BAD_INPUT
    except KeyboardInterrupt:
        print(f"trustseek {args.command}: interrupted; nothing was written", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

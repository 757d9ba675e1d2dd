"""The ``hier-intent`` command line dispatcher. Also ``python -m hier_intent``.

Every command prints a short human summary, shows progress on long work, and exits with status
2 and a one-line reason on bad input.

The commands themselves live with the experiments (:mod:`hier_intent.learning.experiments`).
They are found through the ``hier_intent.commands`` entry-point group (``pyproject.toml``):
each entry point names a ``register(subparsers)`` function that adds its sub-commands, so this
module never names the layers above it, and another package can add commands the same way. A
command's function (``set_defaults(func=...)``) takes the parsed arguments and returns its
one-line summary, or raises :class:`CLIError` (or ``ValueError``, ``KeyError``,
``FileNotFoundError``) for bad input.

Progress and diagnostics go through :mod:`logging` (logger ``"hier_intent"``); ``--quiet``
shows warnings only, ``-v`` adds debug messages.
"""

from __future__ import annotations

import argparse
import logging
import sys
from importlib.metadata import entry_points

__all__ = ["CLIError", "main", "build_parser", "fail", "COMMAND_GROUP"]

#: The entry-point group of ``register(subparsers)`` functions.
COMMAND_GROUP = "hier_intent.commands"

log = logging.getLogger("hier_intent")


class CLIError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


def fail(message: str) -> CLIError:
    """The user-facing error for ``message`` (``raise fail(...)``): one line, exit status 2."""
    return CLIError(message)


def _register_commands(sub) -> None:
    for ep in sorted(entry_points(group=COMMAND_GROUP), key=lambda e: e.name):
        ep.load()(sub)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every sub-command (those of every ``hier_intent.commands`` entry point)."""
    p = argparse.ArgumentParser(prog="hier-intent", description="Pilot intent and trajectory prediction near "
                                "uncontrolled airports from ADS-B reports.")
    p.add_argument("--version", action="store_true", help="print the version and exit")
    p.add_argument("-v", "--verbose", action="store_true", help="debug messages")
    sub = p.add_subparsers(dest="command")
    _register_commands(sub)
    return p


def configure_logging(quiet: bool = False, verbose: bool = False) -> None:
    """Messages of the ``hier_intent`` loggers to stderr as ``[hier-intent] message``."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("[hier-intent] %(message)s"))
    log.handlers[:] = [handler]
    log.propagate = False
    log.setLevel(logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``hier-intent``; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from . import __version__

        print(f"hier-intent {__version__}")
        return 0
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    configure_logging(quiet=bool(getattr(args, "quiet", False)), verbose=bool(args.verbose))
    try:
        summary = args.func(args)
    except (CLIError, KeyError, ValueError, FileNotFoundError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"hier-intent {args.command}: error: {msg}", file=sys.stderr)
        return 2
    print(summary)
    return 0

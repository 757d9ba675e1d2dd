"""The ``hier-intent`` command line dispatcher. Also ``python -m hier_intent``.

Every command prints a short human summary, shows progress on long work, and exits with status
2 and a one-line reason on bad input.

The commands themselves live with the experiments (:mod:`hier_intent.learning.experiments`).
They are found through the ``hier_intent.commands`` entry-point group (``pyproject.toml``):
each entry point names a ``register(subparsers)`` function that adds its sub-commands, so this
module never names the layers above it, and another package can add commands the same way. A
command's function (``set_defaults(func=...)``) takes the parsed arguments and returns its
one-line summary, or raises :class:`CLIError` (or ``ValueError``, ``KeyError``, any
``OSError``) for bad input: one line on stderr naming the file, flag or row, exit status 2.
Ctrl-C prints "interrupted; partial output removed" (exit status 130): outputs are written
atomically (:mod:`hier_intent.outputs`), so an interrupted run leaves no half file.

Progress and diagnostics go through :mod:`logging` (logger ``"hier_intent"``); ``--quiet``
shows warnings only, ``-v`` adds debug messages.
"""

from __future__ import annotations

import argparse
import logging
import sys
from importlib.metadata import entry_points

__all__ = ["CLIError", "main", "build_parser", "fail", "error_line", "run_command", "COMMAND_GROUP"]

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


def error_line(exc: BaseException) -> str:
    """The one-line message of a user-facing failure: an ``OSError`` as ``PATH: reason`` (the file it
    names), a ``KeyError`` by its key, anything else by its text (first line only)."""
    if isinstance(exc, OSError) and exc.strerror:
        where = exc.filename if exc.filename is not None else ""
        reason = exc.strerror[0].lower() + exc.strerror[1:]
        return f"{where}: {reason}" if where else reason
    msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
    text = str(msg).strip() or type(exc).__name__
    return text.splitlines()[0]


def run_command(args) -> int:
    """Run a parsed command: its summary on stdout and status 0, or one line on stderr with status
    2 (bad input: :class:`CLIError`, ``ValueError``, ``KeyError``, any ``OSError``), 130 (SIGINT:
    outputs are written atomically, so nothing partial is left) or 1 (an unexpected error; ``-v``
    shows the traceback)."""
    name = f"hier-intent {args.command}"
    try:
        summary = args.func(args)
    except KeyboardInterrupt:
        print(f"{name}: interrupted; partial output removed", file=sys.stderr)
        return 130
    except (CLIError, KeyError, ValueError, OSError) as exc:
        log.debug("details", exc_info=True)
        print(f"{name}: error: {error_line(exc)}", file=sys.stderr)
        return 2
    except Exception as exc:  # a bug, not bad input: still one line (the traceback with -v)
        log.debug("traceback", exc_info=True)
        print(f"{name}: internal error: {type(exc).__name__}: {error_line(exc)} (run with -v for the "
              f"traceback)", file=sys.stderr)
        return 1
    print(summary)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``hier-intent``; returns the exit status (0 success, 2 bad input, 130 interrupted)."""
    try:
        parser = build_parser()  # imports every command's module
        args = parser.parse_args(argv)
    except KeyboardInterrupt:
        print("hier-intent: interrupted", file=sys.stderr)
        return 130
    if args.version:
        from . import __version__

        print(f"hier-intent {__version__}")
        return 0
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    configure_logging(quiet=bool(getattr(args, "quiet", False)), verbose=bool(args.verbose))
    return run_command(args)

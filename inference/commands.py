"""Sub-commands of ``hier-intent`` provided by the ``inference`` package (see ``hier_intent.cli``)."""

from __future__ import annotations

__all__ = ["register"]


def register(subparsers) -> None:
    """Add this package's sub-commands to the ``hier-intent`` argument parser."""

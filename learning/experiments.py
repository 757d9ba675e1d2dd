"""The thesis's experiments end to end: ``hier-intent reproduce`` and ``hier-intent evaluate``."""

from __future__ import annotations

__all__ = ["register"]


def register(subparsers) -> None:
    """Add ``reproduce`` and ``evaluate`` to the ``hier-intent`` argument parser."""

"""Real ADS-B data at Butler (KBTP) from TrajAir: ``hier-intent trajair``."""

from __future__ import annotations

__all__ = ["register"]


def register(subparsers) -> None:
    """Add ``trajair`` to the ``hier-intent`` argument parser."""

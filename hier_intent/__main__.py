"""``python -m hier_intent`` — the same command line as ``hier-intent``."""

from .cli import main

raise SystemExit(main())

"""``python -m hier_intent`` — the same command line as ``hier-intent``."""

from .cli import main

if __name__ == "__main__":  # importing the module (e.g. the API reference's autosummary) runs nothing
    raise SystemExit(main())

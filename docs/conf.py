"""Sphinx configuration: the user guides (MyST Markdown), the notebooks (executed by myst-nb at
build time, at their small size) and the API reference (autodoc + autosummary + napoleon, from
the numpydoc docstrings).

Build (from the repository root, after ``pip install -e '.[docs]'``)::

    python -m sphinx -W -b html docs docs/_build/html
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# The notebooks run at their small size (they read this flag; the kernel inherits the environment),
# single-threaded BLAS (the build must not oversubscribe a small machine), figures inline.
os.environ.setdefault("HIER_INTENT_NOTEBOOK_SMALL", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.pop("MPLBACKEND", None)

import hier_intent  # noqa: E402

project = "hier-intent"
author = "the hier-intent authors"
copyright = "2026, the hier-intent authors"
release = hier_intent.__version__
version = release

extensions = [
    "myst_nb",                 # Markdown guides (MyST) and notebooks
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",     # numpydoc-style sections
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]

source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "**.ipynb_checkpoints", "jupyter_execute"]
templates_path = ["_templates"]

# ---- MyST
myst_enable_extensions = ["dollarmath", "colon_fence", "deflist"]
myst_heading_anchors = 4          # links to "#section" anchors inside the guides resolve

# ---- notebooks: executed at every build (small size), outputs rendered, an error fails the build
nb_execution_mode = "force"
nb_execution_timeout = 300
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_merge_streams = True

# ---- API reference
autosummary_generate = True
autosummary_imported_members = False
# ignore-module-all: a module documents what it defines; re-exports (hier_intent.NavigationModel, …)
# stay documented once, in their own module.
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": True,
                           "ignore-module-all": True}
autodoc_member_order = "bysource"
autodoc_typehints = "none"        # signatures show names; the numpydoc sections give types, shapes, units
autodoc_mock_imports: list[str] = []
autoclass_content = "class"
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_use_ivar = True
napoleon_preprocess_types = False

# A word of a parameter's type ("tuple of (east, north)") that names attributes of several classes
# is ambiguous for the Python domain's automatic links: leave it as text instead of warning.
# A code block whose language lexer fails on an elision ("…" in a JSON sample) is shown unhighlighted.
suppress_warnings = ["ref.python", "misc.highlighting_failure"]

# ---- HTML
html_theme = "alabaster"
html_title = f"hier-intent {release}"
html_static_path: list[str] = []

# ---- docstrings: the numpydoc docstrings use plain-text mathematics (|ψ̇| ≤ 10 °/s, ``q``²) that
# reStructuredText would read as markup. Escape it here, once, instead of in every docstring.
import re  # noqa: E402

_LITERAL = re.compile(r"(``.+?``)")
#: ``literal`` directly followed by a character that may not end inline markup (e.g. ``q``²).
_LITERAL_GLUED = re.compile(r"(``[^`]+``)(?=[^\s\-.,:;!?\\/'\")\]}>`…])")
#: :role:`target` directly followed by a character that may not end inline markup (``:class:`X`()``).
_ROLE_GLUED = re.compile(r"(:[a-z:]+:`[^`\s][^`]*`)(?=[(\w])")
_TABLE_LINE = re.compile(r"^\s*=+(\s+=+)+\s*$")   # a simple table's rule (no grid tables in docstrings)


def _escape_plain_math(line: str) -> str:
    """Escape ``|`` outside inline literals (absolute values, not substitutions) on a non-table line."""
    if _TABLE_LINE.match(line):
        return line
    parts = _LITERAL.split(line)
    for i in range(0, len(parts), 2):          # even parts lie outside ``literals``
        parts[i] = parts[i].replace("|", r"\|")
    line = _LITERAL_GLUED.sub(r"\1\\ ", "".join(parts))
    return _ROLE_GLUED.sub(r"\1\\ ", line)


def _process_docstring(app, what, name, obj, options, lines):
    lines[:] = [_escape_plain_math(ln) for ln in lines]


def _skip_foreign_members(app, what, name, obj, skip, options):
    """Skip members that scikit-learn generates on estimators (``set_fit_request`` and the like)."""
    module = getattr(obj, "__module__", "") or ""
    if module.startswith("sklearn"):
        return True
    return None


def setup(app):
    app.connect("autodoc-process-docstring", _process_docstring)
    app.connect("autodoc-skip-member", _skip_foreign_members)

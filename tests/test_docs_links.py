"""Every reference in the documentation leads somewhere, inside the repository.

Checked in ``README.md``, ``docs/**/*.md``, the notebooks' Markdown cells and every docstring of the
package (modules, classes, functions, parsed with ``ast`` — nothing is imported to read them):

* Markdown links ``[text](target)`` to relative targets resolve to a file of the repository (anchors
  and web addresses are not followed);
* mentions of repository files (``docs/x.md``, ``hier_intent/io.py``, ``tests/test_x.py::name``,
  ``benchmarks/x.py``, …) name files that exist;
* dotted names ``hier_intent.x.y`` import (the longest importable module, then attributes);
* every thesis equation, algorithm, table and figure number a docstring or guide cites
  ("eq. 3.39", "eqs. 5.6–5.18", "alg. 5", "table 3.2", "fig. 6-6") and every section of
  ``docs/thesis.md`` cited ("docs/thesis.md §6") appears in ``docs/thesis.md``.
"""

from __future__ import annotations

import ast
import importlib
import json
import re
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
THESIS = ROOT / "docs" / "thesis.md"
CODE_DIRS = ("hier_intent", "inference", "learning", "benchmarks")
#: Top-level directories whose files the documentation may name.
REPO_ROOTS = ("hier_intent", "inference", "learning", "tests", "benchmarks", "docs", ".ci")
#: Dotted names that are not modules or attributes (an entry-point group).
NOT_IMPORTABLE = {"hier_intent.commands"}

LINK = re.compile(r"(?<!!)\[[^\]\n]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)|!\[[^\]\n]*\]\(([^)\s]+)\)")
FILE_REF = re.compile(r"(?<![\w./-])((?:%s)/[\w./-]*\w\.(?:py|md|json|ipynb|png|txt|toml|cfg))(?:::\w+)?"
                      % "|".join(re.escape(r) for r in REPO_ROOTS))
DOTTED = re.compile(r"(?<![\w.])(hier_intent(?:\.[A-Za-z_]\w*)+)")
NUM = r"(?:[2-7A][.-]\d{1,2})"
CITE = re.compile(r"\b(eqs?|equations?|algs?|algorithms?|tables?|figs?|figures?)\.?\s+(%s|\d)(?:\s*[–-]\s*(%s|\d))?"
                  % (NUM, NUM), re.I)
SECTION = re.compile(r"docs/thesis\.md`?\s*§\s*(\d+(?:\.\d+)*)")   # its sections are §1–§7 (no subsections)


def _md_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def _markdown_texts() -> list[tuple[str, Path, str]]:
    """(label, base directory for relative links, text) of every guide and notebook Markdown cell."""
    out = []
    for p in _md_files():
        if "_build" in p.parts or "generated" in p.parts:
            continue
        out.append((str(p.relative_to(ROOT)), p.parent, p.read_text(encoding="utf-8")))
    for nb in sorted((ROOT / "docs" / "notebooks").glob("*.ipynb")):
        cells = json.loads(nb.read_text(encoding="utf-8"))["cells"]
        text = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "markdown")
        out.append((str(nb.relative_to(ROOT)), nb.parent, text))
    return out


@lru_cache(maxsize=1)
def _docstrings() -> tuple[tuple[str, str], ...]:
    """(``file:line``, docstring) of every module, class and function of the code directories."""
    out = []
    for d in CODE_DIRS:
        for p in sorted((ROOT / d).rglob("*.py")):
            tree = ast.parse(p.read_text(encoding="utf-8"))
            for node in ast.walk(tree):
                if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                    doc = ast.get_docstring(node, clean=False)
                    if doc:
                        out.append((f"{p.relative_to(ROOT)}:{getattr(node, 'lineno', 1)}", doc))
    return tuple(out)


def _all_texts():
    yield from ((label, text) for label, _, text in _markdown_texts())
    yield from _docstrings()


def test_markdown_links_resolve():
    bad = []
    for label, base, text in _markdown_texts():
        for m in LINK.finditer(text):
            target = m.group(1) or m.group(2)
            if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
                continue  # a web address or an anchor on the same page
            path = (base / target.split("#", 1)[0]).resolve()
            if not path.exists() or ROOT not in path.parents and path != ROOT:
                bad.append(f"{label}: [{target}]")
    assert not bad, bad


def test_file_references_exist():
    bad = []
    for label, text in _all_texts():
        for m in FILE_REF.finditer(text):
            ref = m.group(1)
            if re.search(r"(^|/)[A-Z_]{3,}(\.|/|$)", ref):  # a placeholder (benchmarks/NAME.py)
                continue
            if not (ROOT / ref).exists():
                bad.append(f"{label}: {ref}")
    assert not bad, sorted(set(bad))


def _resolves(name: str) -> bool:
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        try:
            for attr in parts[i:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return False
        return True
    return False


def test_dotted_names_import():
    names: dict[str, str] = {}
    for label, text in _all_texts():
        for m in DOTTED.finditer(text):
            names.setdefault(m.group(1).rstrip("."), label)
    bad = [f"{label}: {n}" for n, label in sorted(names.items()) if n not in NOT_IMPORTABLE and not _resolves(n)]
    assert not bad, bad


@lru_cache(maxsize=1)
def _thesis_items() -> tuple[frozenset, frozenset, frozenset, frozenset]:
    """Numbers restated in docs/thesis.md: (equations "3.39", figures "6-6", algorithms "5", tables "3.2")."""
    text = THESIS.read_text(encoding="utf-8")
    dotted = frozenset(re.findall(r"(?<![\w.])([2-7A]\.\d{1,2})(?![\d])", text))
    dashed = frozenset(re.findall(r"(?<![\w-])([1-6A]-\d{1,2})(?![\d])", text))
    algs = frozenset(n for pair in re.findall(r"\balgs?\.\s*(\d)(?:\s*(?:–|and|,)\s*(\d))?", text)
                     for n in pair if n)
    tables = frozenset(re.findall(r"\btables?\s+([2-6A]\.\d)", text, re.I))
    return dotted, dashed, algs, tables


def missing_citations(texts) -> list[str]:
    """The citations of ``texts`` ((label, text) pairs) whose numbers docs/thesis.md does not restate."""
    dotted, dashed, algs, tables = _thesis_items()
    missing = []
    for label, text in texts:
        for m in CITE.finditer(text):
            kind = m.group(1).lower()
            for num in filter(None, (m.group(2), m.group(3))):
                if kind.startswith("alg"):
                    ok = num in algs
                elif kind.startswith("fig"):
                    ok = "-" not in num or num in dashed
                elif kind.startswith("table"):
                    ok = num in tables
                else:  # equations
                    ok = "." not in num or num in dotted
                if not ok:
                    missing.append(f"{label}: {m.group(0)}")
    return sorted(set(missing))


def test_thesis_numbers_cited_are_restated():
    assert not missing_citations((label, text) for label, text in _all_texts() if label != "docs/thesis.md")


def test_the_check_flags_numbers_the_thesis_page_lacks():
    fake = [("x.py:1", "Implements eq. 3.99, alg. 9, fig. 6-99 and table 3.9; eqs. 5.6–5.99.")]
    assert missing_citations(fake) == ["x.py:1: alg. 9", "x.py:1: eq. 3.99", "x.py:1: eqs. 5.6–5.99",
                                       "x.py:1: fig. 6-99", "x.py:1: table 3.9"]


def test_thesis_sections_cited_exist():
    headings = set(re.findall(r"^## (\d+)\. ", THESIS.read_text(encoding="utf-8"), re.M))
    assert headings == {str(i) for i in range(1, 8)}
    bad = [f"{label}: §{n}" for label, text in _all_texts() for n in SECTION.findall(text) if n not in headings]
    assert not bad, bad


@pytest.mark.parametrize("citation", ["eq. 3.39", "eqs. 5.6–5.18", "alg. 6", "table 3.2", "fig. 6-6",
                                      "eqs. A.6–A.7"])
def test_the_check_sees_citations(citation):
    """The citation pattern matches the forms the code uses (a check that matched nothing could not fail)."""
    m = CITE.search(f"see {citation} here")
    assert m and m.group(2)

"""No private name crosses the boundary of the filter modules (issue #14 §7).

Scope: the IMM / Kalman / estimator / HMM / behavior / DBN-engine modules. No module of the project
imports a private name (``_x``) from one of them, and none of them imports a private name from
another module.
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FILTER_MODULES = {"imm", "kalman", "estimation", "hmm", "behavior_hmm", "dbn_exact", "dbn_approx"}


def _imports(path):
    """(module, name) of every ``from module import name`` in a file (relative imports resolved to the
    last dotted part, which is all this test needs)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            for alias in node.names:
                yield node.module.rsplit(".", 1)[-1], alias.name


def test_no_private_name_crosses_the_filter_modules():
    dirs = ("hier_intent", "inference", "learning", "tests", "benchmarks")
    files = [p for d in dirs for p in (ROOT / d).rglob("*.py")]
    assert len(files) > 50
    bad = []
    for path in files:
        mine = path.parent.name == "inference" and path.stem in FILTER_MODULES
        for module, name in _imports(path):
            if name.startswith("_") and not name.startswith("__") and (module in FILTER_MODULES or mine):
                bad.append(f"{path.relative_to(ROOT)}: from {module} import {name}")
    assert not bad, "\n".join(bad)

"""The public API is type-checked: ``python -m mypy`` on the modules ``[tool.mypy]`` names.

The configuration lives in ``pyproject.toml`` (``files`` = the public modules by import path,
``follow_imports = "silent"``, heavy untyped libraries not followed); a cold run takes about
10–20 s on two cores. mypy cannot follow the editable install's mapping of ``inference/`` and
``learning/`` into ``hier_intent``, so it runs on a tree of symbolic links laid out as the
installed package. Skipped when mypy is not installed (it is in the ``test`` extra).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mypy")
try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    tomllib = pytest.importorskip("tomli")

ROOT = Path(__file__).resolve().parents[1]


LAYERS = {"hier_intent/inference": ROOT / "inference", "hier_intent/learning": ROOT / "learning"}


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("mypy_cache")


@pytest.fixture(scope="module")
def package_tree(tmp_path_factory) -> Path:
    """``hier_intent/`` as installed: links to the model layer's files and to inference/, learning/."""
    top = tmp_path_factory.mktemp("layout")
    pkg = top / "hier_intent"
    pkg.mkdir()
    for entry in (ROOT / "hier_intent").iterdir():
        if entry.name != "__pycache__":
            (pkg / entry.name).symlink_to(entry)
    for name, src in LAYERS.items():
        (top / name).symlink_to(src, target_is_directory=True)
    return top


def _mypy(cache_dir: Path, tree: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"),
                           "--cache-dir", str(cache_dir), *args], cwd=tree,
                          capture_output=True, text=True, timeout=300)


def test_the_public_modules_are_configured():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mypy"]
    files = set(cfg["files"])
    assert {"hier_intent/__init__.py", "hier_intent/io.py", "hier_intent/plotting.py",
            "hier_intent/inference/tracker.py", "hier_intent/inference/config.py",
            "hier_intent/learning/navigation_learner.py"} <= files

    def source(f: str) -> Path:
        for name, src in LAYERS.items():
            if f.startswith(name + "/"):
                return src / f[len(name) + 1:]
        return ROOT / f

    assert all(source(f).is_file() for f in files)
    assert cfg["follow_imports"] == "silent" and cfg["ignore_missing_imports"] is True
    assert (ROOT / "hier_intent" / "py.typed").is_file()


def test_mypy_passes_on_the_public_modules(cache_dir, package_tree):
    res = _mypy(cache_dir, package_tree)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]
    assert "Success" in res.stdout


def test_mypy_sees_the_signatures_through_the_lazy_exports(cache_dir, package_tree, tmp_path):
    """A notebook's misuse of ``hier_intent.<entry point>`` is an error: the exports are not ``Any``."""
    probe = tmp_path / "probe_api.py"
    probe.write_text("import hier_intent\n\n"
                     "reports = hier_intent.read_trajair(1.5)\n"
                     "n: int = hier_intent.plot_flights(reports, 'thesis')\n"
                     "ap: str = hier_intent.load_airport('thesis')\n"
                     "trk: str = hier_intent.IntentTracker(hier_intent.faa_pattern_model('thesis'))\n")
    res = _mypy(cache_dir, package_tree, str(probe))
    assert res.returncode == 1, res.stdout + res.stderr
    errors = [line for line in res.stdout.splitlines() if ": error:" in line]
    assert len(errors) == 4, res.stdout
    assert 'Argument 1 to "read_trajair" has incompatible type "float"' in errors[0]
    assert '"Figure", variable has type "int"' in errors[1]
    assert '"Airport", variable has type "str"' in errors[2]
    assert '"IntentTracker", variable has type "str"' in errors[3]  # the upper layers are seen too

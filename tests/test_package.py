"""The import names are ``hier_intent``, ``hier_intent.inference`` and ``hier_intent.learning``.

Nothing installs a top-level ``inference`` or ``learning`` (both names belong to unrelated
projects on the public index). The wheel test builds the wheel from this checkout, installs it
into a fresh virtual environment (its dependencies borrowed from the running environment
through a ``.pth`` file, so nothing is downloaded) and imports every module from there.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

import hier_intent
import hier_intent.inference
import hier_intent.learning

ROOT = Path(__file__).resolve().parents[1]
LAYER_DIRS = {"hier_intent": "hier_intent", "hier_intent.inference": "inference",
              "hier_intent.learning": "learning"}


def test_packages_are_this_project():
    for mod in (hier_intent, hier_intent.inference, hier_intent.learning):
        assert getattr(mod, "PROJECT", None) == "hier-intent", mod
        assert Path(mod.__file__).resolve().parent == ROOT / LAYER_DIRS[mod.__name__], mod.__file__


def _runtime_source(text: str) -> str:
    """The source without its ``if TYPE_CHECKING:`` blocks (imports for type checkers, never run)."""
    return re.sub(r"^([ \t]*)if TYPE_CHECKING:[ \t]*(?:#.*)?\n(?:(?:\1[ \t]+\S.*|[ \t]*)\n)*", "", text, flags=re.M)


def _imports(path: Path) -> list[str]:
    pattern = r"^\s*(?:from|import)\s+((?:hier_intent|inference|learning)[\w.]*)"
    return re.findall(pattern, _runtime_source(path.read_text()), flags=re.M)


def test_type_checking_blocks_are_the_only_imports_left_out():
    src = ("import os\nif TYPE_CHECKING:  # types only\n    from hier_intent.inference.x import A\n\n    import hier_intent.learning\n"
           "from hier_intent.io import B\ndef f():\n    if TYPE_CHECKING:\n        import learning.y\n"
           "    from hier_intent.inference import z\n")
    assert _runtime_source(src) == "import os\nfrom hier_intent.io import B\ndef f():\n    from hier_intent.inference import z\n"


def test_no_top_level_inference_or_learning_imports():
    for layer in ("hier_intent", "inference", "learning", "tests", "benchmarks"):
        for path in (ROOT / layer).rglob("*.py"):
            bad = [m for m in _imports(path) if m.split(".")[0] in ("inference", "learning")]
            assert not bad, f"{path} imports {bad}: use hier_intent.inference / hier_intent.learning"


def test_imports_flow_one_way():
    """model ← inference ← learning ← experiments: no layer imports one above it."""
    for path in (ROOT / "hier_intent").rglob("*.py"):
        bad = [m for m in _imports(path) if m.startswith(("hier_intent.inference", "hier_intent.learning"))]
        assert not bad, f"{path} imports {bad}: the model layer never imports inference or learning"
    for path in (ROOT / "inference").rglob("*.py"):
        bad = [m for m in _imports(path) if m.startswith("hier_intent.learning")]
        assert not bad, f"{path} imports {bad}: inference never imports learning"
    for path in (ROOT / "learning").rglob("*.py"):
        if "experiments" in path.relative_to(ROOT / "learning").parts:
            continue
        bad = [m for m in _imports(path) if m.startswith("hier_intent.learning.experiments")]
        assert not bad, f"{path} imports {bad}: the library never imports the experiments"


def _build_wheel(out: Path) -> Path:
    # from a copy of the tracked tree: setuptools' in-tree build/ directory could hold stale files
    src = out.parent / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", ".venv", "venv", "build", "runs", "*.egg-info",
                                                             "__pycache__", ".pytest_cache", ".hypothesis"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "--wheel-dir", str(out), str(src)], check=True, capture_output=True, text=True)
    (wheel,) = out.glob("hier_intent-*.whl")
    return wheel


def test_wheel_installs_only_the_hier_intent_namespace(tmp_path):
    wheel = _build_wheel(tmp_path / "dist")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith((".dist-info", ".data"))}
    assert tops == {"hier_intent"}, tops
    for sub in ("inference", "learning"):
        assert f"hier_intent/{sub}/__init__.py" in names
    assert "hier_intent/py.typed" in names
    assert "hier_intent/data/airports.json" in names
    for f in (ROOT / "hier_intent" / "data" / "encounter_model").iterdir():
        assert f"hier_intent/data/encounter_model/{f.name}" in names, f
    # every package directory of the source tree is in the wheel
    for layer, src in LAYER_DIRS.items():
        for init in (ROOT / src).rglob("__init__.py"):
            rel = init.relative_to(ROOT / src).as_posix()
            assert f"{layer.replace('.', '/')}/{rel}" in names, f"{init} is not packaged"

    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    # the wheel's files, unpacked into the fresh environment's site-packages (what pip does)
    zipfile.ZipFile(wheel).extractall(site)
    # its dependencies from the running environment; a .pth added there processes no further .pth
    # files, so this environment's editable install of the project is not visible
    Path(site, "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    probe = (
        "import importlib, pkgutil, hier_intent\n"
        "mods = [m.name for m in pkgutil.walk_packages(hier_intent.__path__, 'hier_intent.')]\n"
        "assert 'hier_intent.inference.imm' in mods and 'hier_intent.learning.baum_welch' in mods, mods\n"
        "for name in mods:\n"
        "    if not name.endswith('__main__'): importlib.import_module(name)\n"
        "assert hier_intent.__file__.startswith(%r), hier_intent.__file__\n"
        "for top in ('inference', 'learning'):\n"
        "    try:\n"
        "        importlib.import_module(top)\n"
        "    except ModuleNotFoundError:\n"
        "        pass\n"
        "    else:\n"
        "        raise SystemExit(top + ' is importable')\n"
        "print(len(mods))\n" % site
    )
    res = subprocess.run([str(py), "-c", probe], cwd=tmp_path, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    assert int(res.stdout.split()[-1]) > 40
    # the commands come from the installed entry points
    cli = subprocess.run([str(py), "-m", "hier_intent", "--help"], cwd=tmp_path, capture_output=True, text=True)
    assert cli.returncode == 0, cli.stderr[-2000:]
    for command in ("simulate", "plot", "learn", "predict", "reproduce", "evaluate", "trajair", "compare-inference"):
        assert command in cli.stdout, command

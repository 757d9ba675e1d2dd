"""The imported packages are this project's, not the unrelated PyPI distributions."""

from pathlib import Path

import hier_intent
import inference
import learning

ROOT = Path(__file__).resolve().parents[1]


def test_packages_are_this_project():
    for mod in (hier_intent, inference, learning):
        assert getattr(mod, "PROJECT", None) == "hier-intent", mod
        assert Path(mod.__file__).resolve().parent == ROOT / mod.__name__, mod.__file__


def test_model_layer_does_not_import_inference_or_learning():
    import re

    for path in (ROOT / "hier_intent").rglob("*.py"):
        text = path.read_text()
        bad = re.findall(r"^\s*(?:from|import)\s+(inference|learning)\b", text, flags=re.M)
        assert not bad, f"{path} imports {bad}: imports must flow hier_intent <- inference <- learning"
    for path in (ROOT / "inference").rglob("*.py"):
        bad = re.findall(r"^\s*(?:from|import)\s+learning\b", path.read_text(), flags=re.M)
        assert not bad, f"{path} imports learning"

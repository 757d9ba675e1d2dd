"""Every notebook in docs/notebooks runs top to bottom (at the small sizes it sets)."""

from pathlib import Path

import pytest

NOTEBOOK_DIR = Path(__file__).resolve().parents[1] / "docs" / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
#: Notebooks that must exist (a renamed or deleted one would otherwise drop out of the glob silently).
EXPECTED = ("01_quickstart.ipynb", "02_exact_vs_approximate.ipynb")


def test_expected_notebooks_present():
    assert set(EXPECTED) <= {p.name for p in NOTEBOOKS}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs(path, tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    # the kernel inherits the environment: notebooks with a size flag run at their small size
    monkeypatch.setenv("HIER_INTENT_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    nb = nbformat.read(path, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), "commit notebooks with outputs cleared"
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    errors = [o for o in outputs if o.get("output_type") == "error"]
    assert not errors, [f"{o['ename']}: {o['evalue']}" for o in errors]
    # the kernel's warnings do not reach pytest's filterwarnings=error: fail on them here
    warned = [o["text"] for o in outputs if o.get("output_type") == "stream" and o.get("name") == "stderr"
              and "Warning" in o.get("text", "")]
    assert not warned, warned

"""Every notebook in docs/notebooks runs top to bottom at its small size, and is stored with its outputs.

The kernel inherits the environment: ``HIER_INTENT_NOTEBOOK_SMALL=1`` (each notebook's small size),
``MPLBACKEND=Agg`` (no window; the notebooks' ``%matplotlib inline`` still renders their figures as
PNG outputs), one BLAS thread, and ``HIER_INTENT_TRAJAIR`` = the committed TrajAir fixture (notebook
04 then reads the fixture instead of the full 7days1 split, so that it takes seconds). Notebook 05
runs ``hier-intent reproduce --size tiny`` (minutes) and 06 simulates, learns and tracks (about 20 s
of CPU): both are marked slow.
"""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "docs" / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
FIXTURE = ROOT / "tests" / "data" / "trajair_fixture"
#: Notebooks that must exist (a renamed or deleted one would otherwise drop out of the glob silently).
EXPECTED = ("01_quickstart.ipynb", "02_exact_vs_approximate.ipynb", "03_context_priors.ipynb", "04_trajair.ipynb",
            "05_thesis_figures.ipynb", "06_your_airport.ipynb")
#: Notebooks whose small size still takes long (excluded from the default run): 05 runs `reproduce`
#: (minutes); 06 simulates, learns and runs the tracker twice (≈ 20 s of CPU); 03 learns on the
#: TrajAir fixture, simulates daily traffic and runs the tracker three times.
SLOW = {"03_context_priors.ipynb", "05_thesis_figures.ipynb", "06_your_airport.ipynb"}
#: Notebooks that must show at least this many figures (image outputs) when run.
MIN_FIGURES = {"01_quickstart.ipynb": 1, "03_context_priors.ipynb": 2, "04_trajair.ipynb": 4, "05_thesis_figures.ipynb": 4,
               "06_your_airport.ipynb": 3}


def _images(nb) -> int:
    return sum("image/png" in o.get("data", {}) for c in nb.cells if c.cell_type == "code"
               for o in c.get("outputs", []))


def test_expected_notebooks_present():
    assert set(EXPECTED) <= {p.name for p in NOTEBOOKS}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_stored_with_outputs(path):
    """A reader browsing the repository sees results: every code cell was executed, figures included."""
    nbformat = pytest.importorskip("nbformat")
    nb = nbformat.read(path, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.get("execution_count") for c in code), "store the notebook executed (with outputs)"
    assert not [o for c in code for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert _images(nb) >= MIN_FIGURES.get(path.name, 1)
    # the figures display: no notebook forces a non-interactive backend that would hide them
    assert not any("matplotlib.use(" in c.source for c in code), "use the inline backend (%matplotlib inline)"
    assert any(c.cell_type == "markdown" and "conclusion" in c.source.lower() for c in nb.cells), \
        "each notebook ends its story with a conclusion"


def _params():
    for p in NOTEBOOKS:
        marks = [pytest.mark.slow] if p.name in SLOW else []
        yield pytest.param(p, marks=marks, id=p.name)


@pytest.mark.parametrize("path", list(_params()))
def test_notebook_runs(path, tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.setenv("HIER_INTENT_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("HIER_INTENT_TRAJAIR", str(FIXTURE))
    nb = nbformat.read(path, as_version=4)
    for c in nb.cells:  # run from a clean state
        if c.cell_type == "code":
            c.outputs, c.execution_count = [], None
    client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                                     resources={"metadata": {"path": str(NOTEBOOK_DIR)}})
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    errors = [o for o in outputs if o.get("output_type") == "error"]
    assert not errors, [f"{o['ename']}: {o['evalue']}" for o in errors]
    # the kernel's warnings do not reach pytest's filterwarnings=error: fail on them here
    warned = [o["text"] for o in outputs if o.get("output_type") == "stream" and o.get("name") == "stderr"
              and "Warning" in o.get("text", "")]
    assert not warned, warned
    # figures are rendered as outputs (inline backend), not hidden by the Agg backend of the environment
    assert _images(nb) >= MIN_FIGURES.get(path.name, 0)

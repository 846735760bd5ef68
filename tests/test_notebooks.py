"""The notebooks in notebooks/: stored clean, and executing without errors (CI sizes).

The fast test checks the stored files: valid nbformat, no outputs or execution counts, the
"python3" kernel, and a first code cell that reads DOB_DESIGN_CI. The slow test executes every
notebook with nbclient in a fresh kernel, with DOB_DESIGN_CI=1 (small grids and budgets) and
notebooks/ as the working directory, and fails on any cell error.
"""

from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
EXPECTED = ["01_paper_example.ipynb", "02_gamma_mu_tradeoff.ipynb",
            "03_uncertainty_size.ipynb"]
CELL_TIMEOUT = 600  # seconds per cell


def test_the_notebooks_are_there():
    assert set(EXPECTED) <= {p.name for p in NOTEBOOKS}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_stored_notebook_is_valid_and_has_no_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    assert nb.metadata.kernelspec.name == "python3"
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code, "a notebook without code"
    for cell in code:
        assert cell.outputs == [], f"stored outputs in cell {cell.get('id')}: clear them"
        assert cell.execution_count is None, f"execution count in cell {cell.get('id')}"
    assert 'CI = os.environ.get("DOB_DESIGN_CI") == "1"' in code[0].source, \
        "the first code cell must be the parameters cell reading DOB_DESIGN_CI"


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes(path, monkeypatch):
    nbclient = pytest.importorskip("nbclient")
    # The kernel inherits this environment: DOB_DESIGN_CI=1 selects the small CI sizes.
    monkeypatch.setenv("DOB_DESIGN_CI", "1")
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT, kernel_name="python3",
                                     resources={"metadata": {"path": str(NOTEBOOK_DIR)}})
    client.execute()  # raises CellExecutionError on the first failing cell
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if o.output_type == "error"]
    assert not errors, [f"{o.ename}: {o.evalue}" for o in errors]
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if o.output_type == "display_data" and "image/png" in o.get("data", {})]
    assert images, "the notebook produced no figure"

"""The notebooks in notebooks/: stored clean, and executing without errors (CI sizes).

The fast test checks the stored files: valid nbformat, no outputs or execution counts, the
"python3" kernel, and a first code cell that reads DOB_DESIGN_CI. The slow test executes every
notebook with nbclient in a fresh kernel, with DOB_DESIGN_CI=1 (small grids and budgets) and
notebooks/ as the working directory, and fails on any cell error. The notebooks are
independent, so the selected ones execute at once, each in its own kernel (one event loop
drives them all): on several cores they run side by side.
"""

import asyncio
import os
from pathlib import Path

import nbformat  # the test extra's (with nbclient): a missing one fails, never skips
import pytest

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


def execute_all(paths) -> dict:
    """Each notebook of ``paths`` executed in a fresh kernel, all at once: path -> (the
    executed notebook, the exception that stopped it or None)."""
    import nbclient

    async def one(path):
        nb = nbformat.read(path, as_version=4)
        client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT, kernel_name="python3",
                                         resources={"metadata": {"path": str(NOTEBOOK_DIR)}})
        try:
            await client.async_execute()  # raises CellExecutionError on the first failing cell
        except Exception as exc:  # noqa: BLE001 - handed to the notebook's own test
            return nb, exc
        return nb, None

    async def every():
        return await asyncio.gather(*(one(p) for p in paths))

    return dict(zip(paths, asyncio.run(every())))


@pytest.fixture(scope="module")
def executed(request):
    """The notebooks whose execution test is selected, executed together with DOB_DESIGN_CI=1
    (the kernels inherit this environment: it selects the small CI sizes). Side by side, each
    kernel computes its certify's tasks in its own process (DOB_DESIGN_PROCESSES=1 unless set:
    the certificate is the same for any number of processes, and forking more workers than
    cores only costs time)."""
    paths = [item.callspec.params["path"] for item in request.session.items
             if getattr(item, "originalname", None) == "test_notebook_executes"]
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DOB_DESIGN_CI", "1")
        if len(paths) > 1 and not os.environ.get("DOB_DESIGN_PROCESSES"):
            mp.setenv("DOB_DESIGN_PROCESSES", "1")
        return execute_all(paths)


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes(path, executed):
    nb, exc = executed[path]
    if exc is not None:
        raise exc
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if o.output_type == "error"]
    assert not errors, [f"{o.ename}: {o.evalue}" for o in errors]
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if o.output_type == "display_data" and "image/png" in o.get("data", {})]
    assert images, "the notebook produced no figure"

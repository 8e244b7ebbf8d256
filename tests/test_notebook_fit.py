"""notebooks/fit_gradient.ipynb executes without error (its last cell asserts the fit)."""

from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parent.parent / "notebooks" / "fit_gradient.ipynb"


def test_fit_gradient_notebook_executes():
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    # 60 s per cell: the whole notebook takes ~15-30 s on 2 busy cores.
    nbclient.NotebookClient(nb, timeout=60, kernel_name="python3",
                            resources={"metadata": {"path": str(NOTEBOOK.parent.parent)}}).execute()
    outputs = "".join(o.get("text", "") for c in nb.cells for o in c.get("outputs", []))
    assert "A = " in outputs and "elapsed" in outputs

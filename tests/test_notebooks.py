"""Notebooks run top to bottom at a tiny size (public API only)."""

import os

import nbformat
import pytest
from nbclient import NotebookClient

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# The SHPB notebook (77 s here: a fresh kernel compiles the coupled FEM-DEM step) runs with the
# slow tests to keep the default suite under 15 min on 2 cores; its tiny case is the same as
# tests/test_shpb.py's contract test, which stays in the default suite.
@pytest.mark.parametrize("name", ["drop_test.ipynb", pytest.param("shpb.ipynb", marks=pytest.mark.slow)])
def test_notebook_executes(name, monkeypatch):
    monkeypatch.setenv("JAXDEM_NB_SCALE", "tiny")
    nb = nbformat.read(os.path.join(HERE, "notebooks", name), as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": os.path.join(HERE, "notebooks")}}).execute()
    assert any(c.get("outputs") for c in nb.cells if c.cell_type == "code")

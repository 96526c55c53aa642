"""The slump calibration notebook runs top to bottom at a tiny size (public API only)."""

import os

import nbformat
import pytest
from nbclient import NotebookClient

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.slow  # 54 s here; the calibration pieces it uses are in tests/test_calibrate.py
def test_slump_calibration_notebook_executes(monkeypatch):
    monkeypatch.setenv("JAXDEM_NB_SCALE", "tiny")
    nb = nbformat.read(os.path.join(HERE, "notebooks", "slump_calibration.ipynb"), as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": os.path.join(HERE, "notebooks")}}).execute()
    outs = [c.get("outputs") for c in nb.cells if c.cell_type == "code"]
    assert all(outs[:4]), "every computing cell prints or draws something"
    text = "".join(o.get("text", "") for c in outs for o in c)
    assert "'gradient_method': 'crn_fd'" in text

"""The walkthrough notebook runs top to bottom on the CPU (CI executes it)."""

import os

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = os.path.join(os.path.dirname(__file__), "..")


def test_walkthrough_executes():
    nb = nbformat.read(os.path.join(ROOT, "experiments", "walkthrough.ipynb"), as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": ROOT}}
    )
    client.execute()  # raises CellExecutionError naming the failing cell
    out = "".join(
        o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
    )
    assert "subtasks: 59" in out
    assert "scripted kick succeeds: True" in out
    assert "generated (10, 5) -> (40, 15, 3)" in out

"""Every notebook in notebooks/ runs top to bottom (issue 10), and is stored without outputs.

Each notebook is executed with nbclient in a scratch copy of the folder (a ``configs`` link next
to it, so that its ``../configs/...`` paths resolve and its output files stay out of the repo). A
notebook's own cells assert what they show (finite trajectories, the sea's height range, the
tuned targets)."""

import glob
import os

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NOTEBOOKS = sorted(glob.glob(os.path.join(ROOT, "notebooks", "*.ipynb")))


def test_the_four_notebooks_exist():
    names = {os.path.basename(p) for p in NOTEBOOKS}
    assert {"quickstart.ipynb", "npc_fleet.ipynb", "tuning.ipynb", "brax_env.ipynb"} <= names, names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=os.path.basename)
def test_stored_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert not cell.get("outputs") and cell.get("execution_count") is None, (path, i)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=os.path.basename)
def test_notebook_runs(path, tmp_path):
    work = tmp_path / "notebooks"
    work.mkdir()
    os.symlink(os.path.join(ROOT, "configs"), tmp_path / "configs")
    nb = nbformat.read(path, as_version=4)
    env_before = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = ROOT + (os.pathsep + env_before if env_before else "")
    try:
        NotebookClient(
            nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(work)}}
        ).execute()
    finally:
        if env_before is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = env_before
    errors = [
        o
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
        if o.get("output_type") == "error"
    ]
    assert not errors
    # Something was shown: every notebook prints or draws.
    assert any(c.get("outputs") for c in nb.cells if c.cell_type == "code")

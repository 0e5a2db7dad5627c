"""The notebooks execute from top to bottom at a small size.

Each notebook's first code cell reads ``WDEM_SMALL=1`` and then picks a size that runs in seconds.
With ``nbclient`` and ``ipykernel`` installed the notebook runs in a real Jupyter kernel started
in ``notebooks/`` (as a user would run it); without them its code cells are executed in order
in-process, in one namespace, from the same folder, with matplotlib's non-interactive backend.
A cell that raises fails the test. Together they take about a minute on a laptop CPU, so they are
marked slow: ``python -m pytest tests/test_notebooks.py --runslow``.
"""

import json
import os
import re
import sys
import types
from pathlib import Path

import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
NAMES = ["drop_test", "hopper", "drum_mixer", "funnel_study", "force_chains", "bag_filling", "fabric_conveyor",
         "body_in_bed", "calibrate_repose"]


def _have_nbclient() -> bool:
    try:
        import ipykernel  # noqa: F401
        import nbclient  # noqa: F401
        import nbformat  # noqa: F401
    except ImportError:
        return False
    return True


def _execute_with_kernel(path: Path) -> None:
    import nbclient
    import nbformat

    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                                     resources={"metadata": {"path": str(path.parent)}})
    client.execute()


def _execute_in_process(path: Path, monkeypatch) -> None:
    import matplotlib

    matplotlib.use("Agg")
    try:
        import IPython.display  # noqa: F401
    except ImportError:  # the cells that show a PNG inline then show nothing
        stub = types.ModuleType("IPython.display")
        stub.Image = lambda *args, **kwargs: None
        monkeypatch.setitem(sys.modules, "IPython", types.ModuleType("IPython"))
        monkeypatch.setitem(sys.modules, "IPython.display", stub)
    cells = json.loads(path.read_text())["cells"]
    namespace = {"__name__": "__main__"}
    cwd = os.getcwd()
    os.chdir(path.parent)
    try:
        for k, cell in enumerate(cells):
            if cell["cell_type"] == "code":
                exec(compile("".join(cell["source"]), f"{path.name}, cell {k}", "exec"), namespace)
    finally:
        os.chdir(cwd)
        import matplotlib.pyplot as plt

        plt.close("all")


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_notebook_executes(name, monkeypatch, tmp_path):
    # run copies in a scratch repository with its examples/ reachable (the notebooks look for it in
    # the parents of their folder); figures must go to the repository's out/ (ignored by git),
    # never next to the notebook
    monkeypatch.setenv("WDEM_SMALL", "1")
    src = NOTEBOOKS / f"{name}.ipynb"
    work = tmp_path / "repo" / "notebooks"
    work.mkdir(parents=True)
    (tmp_path / "repo" / "examples").symlink_to(NOTEBOOKS.parent / "examples")
    path = work / src.name
    path.write_text(src.read_text())
    if _have_nbclient():
        _execute_with_kernel(path)
    else:
        _execute_in_process(path, monkeypatch)
    assert sorted(p.name for p in work.iterdir()) == [src.name], "the notebook wrote files into notebooks/"


def test_notebooks_are_valid_json_with_clean_outputs():
    # committed notebooks are nbformat 4 with no stored outputs, and each reads WDEM_SMALL in its
    # first code cell (the switch the execution test relies on)
    for name in NAMES:
        nb = json.loads((NOTEBOOKS / f"{name}.ipynb").read_text())
        assert nb["nbformat"] == 4
        code = [c for c in nb["cells"] if c["cell_type"] == "code"]
        assert code and all(c["outputs"] == [] and c["execution_count"] is None for c in code)
        assert "WDEM_SMALL" in "".join(code[0]["source"])
        # no figure is written into (or read from) the notebook's own folder: paths go through OUT
        text = "".join("".join(c["source"]) for c in code)
        assert not re.findall(r"(?<!OUT / )'[^']*\.png'", text) and "'out/" not in text and "out='out'" not in text

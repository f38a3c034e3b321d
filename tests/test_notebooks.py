"""Every notebook in notebooks/ runs from top to bottom (shortened runs).

The kernel is this interpreter (``sys.executable -m ipykernel_launcher``), whatever kernel
specs the machine has, so the notebooks see the same environment as the tests.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))


def _kernel_manager():
    from jupyter_client.kernelspec import KernelSpec, KernelSpecManager
    from jupyter_client.manager import AsyncKernelManager

    class ThisInterpreter(KernelSpecManager):
        """Answers every kernel name with a kernel run by this interpreter."""

        def get_kernel_spec(self, kernel_name):
            return KernelSpec(
                argv=[sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
                display_name=f"Python ({sys.executable})", language="python",
                name=kernel_name, resource_dir="",
            )

    return AsyncKernelManager(kernel_name="python3", kernel_spec_manager=ThisInterpreter())


def test_there_are_notebooks():
    assert NOTEBOOKS, "notebooks/ has no .ipynb file"


#: Long enough for the obstacle (at the arm from about 11 s) to hit it without avoidance:
#: the notebook's avoidance runs then have something to avoid (the notebook refuses less).
DURATION_S = 30


def _execute(nb, tmp_path, monkeypatch, duration=DURATION_S):
    monkeypatch.setenv("WHOLEARM_NOTEBOOK_DURATION", str(duration))
    monkeypatch.setenv("WHOLEARM_NOTEBOOK_OUT", str(tmp_path / "runs"))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    client = nbclient.NotebookClient(
        nb, km=_kernel_manager(), timeout=600, allow_errors=False,
        resources={"metadata": {"path": str(tmp_path)}},
    )
    client.execute()  # raises CellExecutionError, with the cell and its traceback, on failure


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    nb = nbformat.read(path, as_version=4)
    _execute(nb, tmp_path, monkeypatch)
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    if path.stem == "reproduce_paper":  # its figures and the viewer are in the outputs
        mimes = {k for o in outputs for k in o.get("data", {})}
        assert "image/png" in mimes and "text/html" in mimes, mimes
        _assert_the_avoidance_acted(tmp_path / "runs", outputs)


def _assert_the_avoidance_acted(runs: Path, outputs) -> None:
    """The notebook's runs, read back from the folders it wrote: the avoidance was needed and
    it worked (the obstacle hits the arm without it, and clears it with the recommended
    preset by moving the arm with tau_o)."""
    import json

    import numpy as np

    def metrics(name):
        return json.loads((runs / name / "metrics.json").read_text())

    for name in ("no-obstacle", "obstacle-no-avoidance", "obstacle-paper-parameters",
                 "obstacle-recommended", "no-obstacle-recommended", "no-obstacle-literal-5"):
        m = metrics(name)
        assert m["completed"] and m["sim_time_s"] == DURATION_S, (name, m["sim_time_s"])
    hit, rec = metrics("obstacle-no-avoidance"), metrics("obstacle-recommended")
    assert hit["collided"] and 2 in hit["collided_links"]
    assert not rec["collided"] and min(rec["min_clearance_per_link_m"]) >= 0.010
    with np.load(runs / "obstacle-recommended" / "run.npz") as z:
        t, tau_o = z["t"], z["tau_o"]
    # The flow acts before the instant the arm without avoidance is hit.
    assert np.max(np.abs(tau_o[t < hit["collision_time_s"]])) > 0.1
    text = "".join(o.get("text", "") for o in outputs)
    assert "without avoidance: links [2" in text and "recommended preset:" in text, text


def test_notebook_fails_loudly_without_the_avoidance_method(tmp_path, monkeypatch):
    """If the gradient flow is not registered the notebook stops with an error; it does not
    skip its avoidance runs and carry on."""
    path = NOTEBOOKS[0].parent / "reproduce_paper.ipynb"
    nb = nbformat.read(path, as_version=4)
    nb.cells.insert(0, nbformat.v4.new_code_cell(
        'from wholearm import avoidance\ndel avoidance.REGISTRY["gradient-flow"]'))
    with pytest.raises(nbclient.exceptions.CellExecutionError,
                       match="'gradient-flow' avoidance method is not registered"):
        _execute(nb, tmp_path, monkeypatch)
    assert not (tmp_path / "runs" / "no-obstacle").exists()  # it stopped before the runs


def test_notebook_refuses_a_duration_with_nothing_to_avoid(tmp_path, monkeypatch):
    nb = nbformat.read(NOTEBOOKS[0].parent / "reproduce_paper.ipynb", as_version=4)
    with pytest.raises(nbclient.exceptions.CellExecutionError, match="at least 30 s"):
        _execute(nb, tmp_path, monkeypatch, duration=8)

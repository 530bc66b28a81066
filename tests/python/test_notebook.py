"""The notebook clients/python/notebooks/paper.ipynb runs from top to bottom without an error,
in a real Jupyter kernel (python3-nbclient, python3-ipykernel), on the module just built."""
import os
import pathlib
import time

import nbclient
import nbformat


def test_paper_notebook_runs():
    path = pathlib.Path(os.environ.get("BIPED_NOTEBOOK", pathlib.Path(__file__).parents[2] / "clients" /
                                       "python" / "notebooks" / "paper.ipynb"))
    nb = nbformat.read(path, as_version=4)
    t0 = time.perf_counter()
    # the kernel inherits PYTHONPATH, so it imports the biped that ctest names
    nbclient.NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
    print(f"\n{path.name}: {len(nb.cells)} cells in {time.perf_counter() - t0:.1f} s")
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if "image/png" in o.get("data", {})]
    assert len(images) >= 4  # Figs. 11, 12, 13 and the R sweep

"""examples/tour.ipynb runs top to bottom, so the tour never rots: every code cell in order,
in one namespace as a kernel would run them, with figures drawn off screen."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import matplotlib
import numpy as np

TOUR = Path(__file__).resolve().parents[1] / "examples" / "tour.ipynb"


def code_cells() -> list[tuple[int, str]]:
    notebook = json.loads(TOUR.read_text())
    assert notebook["nbformat"] == 4
    return [(i, "".join(cell["source"])) for i, cell in enumerate(notebook["cells"])
            if cell["cell_type"] == "code"]


def test_the_tour_runs_top_to_bottom(tmp_path, monkeypatch):
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the tour's work directory
    namespace: dict = {"__name__": "__main__"}
    cells = code_cells()
    assert len(cells) >= 6
    for i, source in cells:
        exec(compile(source, f"{TOUR.name}, cell {i}", "exec"), namespace)
    # What each part promises: a trained artefact on disk, a command that moves the
    # reference, a figure of it, and a sweep with its measurements.
    assert (namespace["work"] / "run").is_dir() and Path(namespace["work"]).parent == tmp_path
    assert not np.allclose(namespace["free"].theta_d, namespace["longer"].theta_d)
    sweep = namespace["response"]["step_length"]
    assert len(sweep["values"]) == len(sweep["implied_step_length_m"]) >= 5
    assert np.isfinite(sweep["hip_rom_deg"]).all()
    assert len(plt.get_fignums()) >= 2
    plt.close("all")

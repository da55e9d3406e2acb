"""`jexo demo --quick` end to end: every stage runs, the report's numbers are sane, a rerun
reuses the finished stages, and a directory the user already has is never written into."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from jexo.cli import main
from jexo.demo.stages import run_stage

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def mean_predictor_mae(demo_dir):
    """The trivial predictor's MAE per step feature: the training subjects' mean feature
    predicted for every window, on the validation and on the external subjects."""
    import numpy as np

    from jexo.data.dataset import load_dataset
    from jexo.names import FEATURES

    report = json.loads((demo_dir / "report.json").read_text())
    cohort = load_dataset(demo_dir / "cohort" / "train")
    validation = cohort.subject_rows(report["train"]["validation_subjects"])
    training = np.setdiff1d(np.arange(len(cohort)), validation)
    mean = cohort.features[training].mean(axis=0)
    out = {}
    for name, labels in (("validation", cohort.features[validation]),
                         ("external", load_dataset(demo_dir / "cohort" / "external").features)):
        error = np.abs(labels - mean).mean(axis=0)
        out[name] = {f: float(error[i]) for i, f in enumerate(FEATURES) if f.startswith("step")}
    return out


def test_the_trained_model_beats_trivial_predictors(demo_dir, mean_predictor_mae):
    """Bounds a broken model fails: better than the training mean on the step length and
    clearance (and not much worse on height and velocity, which tiny learns least), the gait
    phase far better than any constant (25 % mean error on walking), the CPM better than its
    mean (R2 > 0), and the calibrated 2-sigma coverage near its nominal 0.954."""
    report = json.loads((demo_dir / "report.json").read_text())
    assert (demo_dir / "report.md").read_text().count("![") >= 4  # the figures are linked
    for name in ("validation", "external"):
        ev, trivial = report["evaluate"][name], mean_predictor_mae[name]
        for feature, mae in ev["fem_mae"].items():
            factor = 1.0 if ("length" in feature or "clearance" in feature) else 1.15
            assert mae < factor * trivial[feature], (name, feature, mae, trivial[feature])
        for leg in ("l", "r"):
            assert ev["phase_error_pct"][leg] < 10.0, (name, ev["phase_error_pct"])
        assert ev["cpm_r2"]["overall"] > 0.1, (name, ev["cpm_r2"])
        for part in ("fem", "cpm"):
            cov = ev["calibration"][part]["coverage_2sigma"]
            assert 0.85 <= cov <= 0.99, (name, part, cov)


def test_closed_loop_numbers_are_finite_and_in_range(demo_dir):
    report = json.loads((demo_dir / "report.json").read_text())
    loop = report["closed_loop"]
    for kind in ("hip", "knee"):
        power = loop["power_w"][kind]
        assert math.isfinite(power["mean"]) and abs(power["mean"]) < 50.0
    names = [row["name"] for row in loop["segments"]]
    assert any("stairs up" in n for n in names) and any("step length" in n for n in names)
    assert all(row["falls"] == 0 for row in loop["segments"]), loop["segments"]
    assert all(math.isfinite(row["rom_knee_deg"]) and row["rom_knee_deg"] > 5.0
               for row in loop["segments"] if "transparent" not in row["name"])
    assert report["evaluate"]["latency_ms"] > 0.0
    words = (demo_dir / "report.md").read_text().lower()
    for development_talk in ("issue ", "this session", "round one", "round two",
                             "closing note"):
        assert development_talk not in words, development_talk  # words for users


def test_rerun_reuses_every_stage(demo_dir, capsys):
    before = {p: p.stat().st_mtime_ns for p in demo_dir.glob("*/stage.json")}
    assert main(["demo", "--quick", "--out", str(demo_dir)]) == 0
    assert "reusing" in capsys.readouterr().out
    assert before == {p: p.stat().st_mtime_ns for p in demo_dir.glob("*/stage.json")}


def test_refuses_a_directory_that_is_not_a_demo(tmp_path, capsys):
    (tmp_path / "thesis.tex").write_text("precious")
    assert main(["demo", "--quick", "--out", str(tmp_path)]) == 2
    assert "not a jexo demo directory" in capsys.readouterr().err
    assert (tmp_path / "thesis.tex").read_text() == "precious"


def test_an_interrupted_stage_is_run_again(tmp_path):
    def crash(stage_dir):
        (stage_dir / "half.txt").write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_stage(tmp_path, "s", {"a": 1}, crash, log=lambda _: None)
    assert not (tmp_path / "s").exists()  # nothing half-done looks finished
    path, summary, ran = run_stage(tmp_path, "s", {"a": 1}, lambda d: {"x": 1},
                                   log=lambda _: None)
    assert ran and summary == {"x": 1} and not (path / "half.txt").exists()
    assert run_stage(tmp_path, "s", {"a": 1}, lambda d: {"x": 2}, log=lambda _: None)[2] is False
    assert run_stage(tmp_path, "s", {"a": 2}, lambda d: {"x": 3}, log=lambda _: None)[1] == {"x": 3}


def _printed_by(code: str) -> str:
    """stdout + stderr of ``python -c code`` with this checkout's jexo first on the path."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(Path(__file__).resolve().parents[1]), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=600)
    assert done.returncode == 0, done.stderr
    return done.stdout + done.stderr


def test_the_simulation_imports_without_the_warp_probe_message():
    """mujoco.mjx prints "Failed to import warp" on import where its GPU backend is absent;
    jexo (which simulates with MJX's JAX backend) keeps it quiet."""
    if "Failed to import warp" not in _printed_by("import mujoco.mjx"):
        pytest.skip("warp is installed here: mujoco.mjx prints no probe message to hide")
    printed = _printed_by("import jexo.sim.rollout, jexo.sim.x2_model, jexo.demo.run")
    assert "Failed to import" not in printed, printed

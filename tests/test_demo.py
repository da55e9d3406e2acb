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


def test_report_numbers_are_finite_and_in_range(demo_dir):
    report = json.loads((demo_dir / "report.json").read_text())
    assert (demo_dir / "report.md").read_text().count("![") >= 4  # the figures are linked
    for name in ("validation", "external"):
        ev = report["evaluate"][name]
        for feature, mae in ev["fem_mae"].items():
            limit = 0.5 if "velocity" in feature else 0.3  # m or m/s: far above any sane MAE
            assert 0.0 <= mae < limit, (name, feature, mae)
        assert 0.0 <= ev["phase_error_pct"]["l"] < 50.0
        assert -1.0 < ev["cpm_r2"]["overall"] <= 1.0
        for part in ("fem", "cpm"):
            cov = ev["calibration"][part]["coverage_2sigma"]
            assert 0.0 <= cov <= 1.0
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

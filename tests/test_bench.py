"""The bench harness runs a tiny config end to end and writes the documented JSON."""

from __future__ import annotations

import json

import pytest

from jexo.bench import report
from jexo.cli import main
from jexo.models import cpu_kernels

ROW_KEYS = {"impl", "what", "mode", "h", "n", "batch", "median_ms", "p50_ms", "p90_ms", "p99_ms",
            "max_ms", "min_ms", "best_median_ms", "samples", "compile_s"}


def test_summarize_against_numpy_percentiles():
    rounds = [[0.001, 0.003, 0.002], [0.010, 0.004]]
    s = report.summarize(rounds)
    assert s["median_ms"] == pytest.approx(3.0)
    assert s["max_ms"] == pytest.approx(10.0) and s["min_ms"] == pytest.approx(1.0)
    assert s["best_median_ms"] == pytest.approx(2.0)  # round 1: 2 ms, round 2: 7 ms
    assert s["samples"] == 5


def test_ratios_pair_each_jexo_row_with_its_baseline_twin():
    doc = {"results": [
        {"impl": "kernel", "what": "step", "h": 32, "n": 256, "mode": "mc", "batch": 1,
         "median_ms": 2.0, "p99_ms": 4.0, "best_median_ms": 1.5},
        {"impl": "kernel", "what": "step", "h": 32, "n": 32, "mode": "mc", "batch": 1,
         "median_ms": 1.0, "p99_ms": 2.0, "best_median_ms": 1.0},
        {"impl": "tflite", "what": "step", "h": 32, "n": 256, "mode": "mc", "batch": 1,
         "median_ms": 20.0, "p99_ms": 30.0, "best_median_ms": 18.0},
    ], "ratios": []}
    report.add_ratios(doc, ["tflite"])
    assert doc["ratios"] == [{"impl": "kernel", "arch": "paper", "baseline": "tflite", "h": 32,
                              "n": 256, "mode": "mc", "median_ratio": 10.0, "p99_ratio": 7.5,
                              "best_median_ratio": 12.0}]


def test_bench_latency_cli_writes_valid_json(tmp_path, capsys):
    path = tmp_path / "latency.json"
    impl = "kernel" if cpu_kernels.kernels_available() else "xla"  # kernel: quick to compile
    code = main(["bench", "latency", "--impl", impl, "--h", "4", "--n", "3",
                 "--baselines", "none", "--repeats", "2", "--rounds", "1", "--quick",
                 "--json", str(path)])
    assert code == 0
    doc = json.loads(path.read_text())
    assert doc["schema"] == report.SCHEMA and doc["kind"] == "latency"
    assert {"cpu", "cores", "flags", "gpu", "load_before", "load_after"} <= set(doc["machine"])
    assert "jax" in doc["versions"]
    whats = [r["what"] for r in doc["results"]]
    assert whats == ["step", "step", "stage:fem", "stage:sampling", "stage:cpm",
                     "stage:impedance"]
    for row in doc["results"]:
        assert ROW_KEYS <= set(row)
        assert row["h"] == 4 and row["samples"] == 2
        assert 0 < row["min_ms"] <= row["median_ms"] <= row["max_ms"]
    assert [r["mode"] for r in doc["results"][:2]] == ["mc", "sigma"]
    assert doc["results"][1]["n"] == 25  # 2 x 12 + 1 sigma points
    assert "median_ms" in capsys.readouterr().out


def test_bench_throughput_rows(tmp_path):
    from jexo.bench import QUICK, run_throughput

    doc = run_throughput(["xla"], [1, 3], h=4, n=3, timing=QUICK)
    assert [r["batch"] for r in doc["results"]] == [1, 3]
    for row in doc["results"]:
        assert row["steps_per_s"] == pytest.approx(row["batch"] / (row["median_ms"] * 1e-3))
    report.write_json(doc, tmp_path / "t.json")
    assert json.loads((tmp_path / "t.json").read_text())["results"][1]["batch"] == 3


def test_unknown_impl_is_a_user_error(capsys):
    assert main(["bench", "latency", "--impl", "warp9", "--baselines", "none"]) == 2
    assert "unknown" in capsys.readouterr().err


def test_accuracy_mc_composition_is_the_step_itself():
    """The accuracy bench's MC step from given draws equals ``step`` with the same draws."""
    import jax
    import numpy as np

    from jexo.bench.accuracy import QUANTITIES, mc_step_from_draws
    from jexo.models.artefact import init_controller_params
    from jexo.models.cpm import CPMConfig
    from jexo.models.fem import FEMConfig
    from jexo.propagate.command import neutral_command
    from jexo.propagate.step import StepConfig, step

    cfg = StepConfig(n_samples=16, impl="reference", fem=FEMConfig(hidden=4, dense=8),
                     cpm=CPMConfig(widths=(8, 4)))
    params = init_controller_params(jax.random.PRNGKey(1), cfg.fem, cfg.cpm, members=2)
    window = 0.3 * jax.random.normal(jax.random.PRNGKey(2), (30, 15))
    key = jax.random.PRNGKey(3)
    eps = jax.random.normal(key, (16, 12))
    got = mc_step_from_draws(params, window, neutral_command(), eps, cfg)
    want = step(params, window, neutral_command(), key, config=cfg)._asdict()
    for q in QUANTITIES:
        np.testing.assert_allclose(got[q], want[q], rtol=1e-6, atol=1e-7)

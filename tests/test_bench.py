"""The bench harness runs a tiny config end to end and writes the documented JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

from jexo.bench import report
from jexo.cli import main
from jexo.models import cpu_kernels

ROW_KEYS = {"impl", "what", "mode", "h", "n", "batch", "median_ms", "p50_ms", "p90_ms", "p99_ms",
            "max_ms", "min_ms", "best_median_ms", "samples", "compile_s"}


def test_summarize_against_numpy_percentiles():
    rng = np.random.default_rng(0)
    # Two rounds of skewed call times (a few long stalls, as on a shared machine).
    rounds = [rng.lognormal(-7, 0.5, 300).tolist(), rng.lognormal(-6.5, 0.8, 200).tolist()]
    ms = np.concatenate([np.asarray(r) * 1e3 for r in rounds])
    s = report.summarize(rounds)
    for key, q in (("p50_ms", 50), ("p90_ms", 90), ("p99_ms", 99)):
        assert s[key] == pytest.approx(float(np.percentile(ms, q)), rel=1e-12)
    assert s["median_ms"] == pytest.approx(float(np.median(ms)), rel=1e-12)
    assert s["mean_ms"] == pytest.approx(float(ms.mean()), rel=1e-12)
    assert s["max_ms"] == ms.max() and s["min_ms"] == ms.min()
    assert s["best_median_ms"] == pytest.approx(np.median(np.asarray(rounds[0]) * 1e3))
    assert s["samples"] == 500
    assert s["p90_ms"] < s["p99_ms"] < s["max_ms"]  # the tail is not the max in disguise


def _step(impl, arch, n, median, p99=None, best=None, what="step", batch=1, h=32):
    return {"impl": impl, "arch": arch, "what": what, "h": h if arch == "paper" else None,
            "n": n, "mode": "mc", "batch": batch, "median_ms": median,
            "p99_ms": p99 or 2 * median, "best_median_ms": best or median,
            "steps_per_s": batch / (median * 1e-3)}


def test_ratios_pair_each_jexo_row_with_its_baseline_twin_of_the_same_arch():
    doc = {"results": [
        _step("kernel", "paper", 256, 2.0, 4.0, 1.5),
        _step("kernel", "paper", 32, 1.0),
        _step("kernel", "default", 256, 0.5),  # another architecture: no ratio
        _step("tflite", "paper", 256, 20.0, 30.0, 18.0),
    ], "ratios": []}
    report.add_ratios(doc, ["tflite"])
    assert doc["ratios"] == [{"impl": "kernel", "arch": "paper", "baseline": "tflite", "h": 32,
                              "n": 256, "mode": "mc", "batch": 1, "median_ratio": 10.0,
                              "p99_ratio": 7.5, "best_median_ratio": 12.0}]


def test_throughput_ratios_are_steps_per_second_against_the_sequential_replica():
    doc = {"results": [
        _step("kernel", "paper", 256, 8.0, what="batch", batch=16),  # 2000 steps/s
        _step("kernel", "default", 256, 1.0, what="batch", batch=16),
        _step("tflite", "paper", 256, 10.0, what="batch"),  # 100 steps/s
    ], "ratios": []}
    report.add_ratios(doc, ["tflite"])
    assert len(doc["ratios"]) == 1
    ratio = doc["ratios"][0]
    assert (ratio["arch"], ratio["batch"]) == ("paper", 16)
    assert ratio["steps_per_s_ratio"] == pytest.approx(20.0)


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


def test_bench_throughput_cli_honours_arch(tmp_path):
    path = tmp_path / "t.json"
    impl = "kernel" if cpu_kernels.kernels_available() else "xla"
    assert main(["bench", "throughput", "--impl", impl, "--arch", "default", "--batches", "2",
                 "--n", "3", "--baselines", "none", "--repeats", "2", "--rounds", "1",
                 "--json", str(path)]) == 0
    doc = json.loads(path.read_text())
    assert [(r["arch"], r["batch"], r["h"]) for r in doc["results"]] == [("default", 2, None)]
    assert doc["config"]["archs"] == ["default"] and doc["ratios"] == []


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


def test_source_commit_of_an_installed_copy_is_unknown_not_an_enclosing_repos(tmp_path):
    """A copy of jexo inside some other git repository (site-packages under a pyenv clone)
    must not report that repository's commit as jexo's."""
    import importlib.util
    import shutil
    import subprocess
    from pathlib import Path

    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    copy = tmp_path / "site-packages" / "jexo" / "bench" / "report.py"
    copy.parent.mkdir(parents=True)
    shutil.copy(report.__file__, copy)
    spec = importlib.util.spec_from_file_location("report_copy", copy)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.source_commit() == {"commit": None, "dirty": None}
    checkout = Path(report.__file__).resolve().parents[2]
    if (checkout / ".git").exists():  # the tests run from a clone (CI does): its HEAD
        head = subprocess.run(["git", "-C", str(checkout), "rev-parse", "HEAD"], check=True,
                              capture_output=True, text=True).stdout.strip()
        assert report.source_commit()["commit"] == head

"""Calibration to a user (issue 23): a bias the test injects is removed, the calibrated
artefact round-trips and serves, bad input errors clearly."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

from jexo import names
from jexo.errors import JexoError
from tests.test_train import toy_dataset

STEP_LENGTH = [names.FEATURES.index(f"step_length_{s}") for s in names.SIDES]
BIAS_M = 0.04  # a user's landings 4 cm longer (or shorter) than the cohort's rule


@pytest.fixture(scope="module")
def cohort_controller():
    from jexo.train.config import preset
    from jexo.train.fit import train_controller

    params, meta, _ = train_controller(toy_dataset(), preset("tiny"), progress=False)
    return params, meta


def biased_user(bias_m: float):
    """One unseen toy user's level walking, with a personal step-length bias: the first
    half in time calibrates, the second half tests."""
    user = toy_dataset(n_subjects=1, seed=7)
    user = user.select(user.condition == names.TRIAL_CONDITIONS.index("level"))
    features = user.features.copy()
    features[:, STEP_LENGTH] += bias_m
    user = dataclasses.replace(user, features=features)
    first = np.arange(len(user)) < len(user) // 2
    return user.select(first), user.select(~first)


def _step_length_bias(params, meta, data) -> float:
    from jexo.evaluate.predict import predict_feature_gaussian
    from jexo.propagate.step import StepConfig

    mu = predict_feature_gaussian(params, data.windows,
                                  StepConfig(fem=meta.fem, cpm=meta.cpm))["mu_f"]
    return float(np.mean(mu[:, STEP_LENGTH] - data.features[:, STEP_LENGTH]))


@pytest.mark.parametrize("method", ["ridge", "bias", "affine"])
def test_calibration_removes_an_injected_user_bias(cohort_controller, method):
    """Two users whose landings differ by 8 cm at the same joint angles: the cohort
    controller can be right for at most one; calibrated, both lose their bias."""
    from jexo.train.calibrate import CalibrationConfig, calibrate_controller

    params, meta = cohort_controller
    before, after = {}, {}
    for bias in (BIAS_M, -BIAS_M):
        calib, test = biased_user(bias)
        before[bias] = _step_length_bias(params, meta, test)
        new, new_meta, report = calibrate_controller(params, meta, calib,
                                                     CalibrationConfig(method=method),
                                                     {"user": "S00", "minutes": 0.1})
        after[bias] = _step_length_bias(new, new_meta, test)
        assert new_meta.calibration["user"] == "S00"
        assert new_meta.calibration["method"] == method
        assert report["feature_sigma_scale"]["step_length_l"] > 0
        # Only the output layer moved.
        for path in ("conv_0", "dense"):
            for a, b in zip(jax.tree.leaves(new.fem[path]), jax.tree.leaves(params.fem[path]),
                            strict=True):
                np.testing.assert_array_equal(a, b)
    assert before[BIAS_M] - before[-BIAS_M] == pytest.approx(-2 * BIAS_M, abs=1e-4)
    assert max(abs(b) for b in after.values()) < 0.25 * BIAS_M, (before, after)


def test_calibrated_artefact_round_trips_and_serves(cohort_controller, tmp_path):
    import jexo
    from jexo.models.artefact import load_artefact, save_artefact
    from jexo.train.calibrate import calibrate_controller

    params, meta = cohort_controller
    calib, test = biased_user(BIAS_M)
    new, new_meta, _ = calibrate_controller(
        params, meta, calib, record={"user": "S00", "logs": ["a.csv"], "minutes": 2.0,
                                     "start_s": 0.0, "end_s": 12.0})
    save_artefact(tmp_path / "user", new, new_meta)
    restored, restored_meta = load_artefact(tmp_path / "user")
    assert restored_meta.calibration == new_meta.calibration
    for a, b in zip(jax.tree.leaves(restored), jax.tree.leaves(new), strict=True):
        np.testing.assert_array_equal(a, b)
    controller = jexo.load(tmp_path / "user", n_samples=16)
    ref = controller.step(test.windows[0])
    assert np.all(np.isfinite(np.asarray(ref.theta_d))) and np.asarray(ref.K).shape == (4,)
    # It steps like the calibrated params it was saved from.
    mu = float(ref.mu_f[STEP_LENGTH[0]])
    assert mu == pytest.approx(float(np.asarray(jexo.Controller.from_params(
        new, new_meta, n_samples=16).step(test.windows[0]).mu_f)[STEP_LENGTH[0]]), abs=1e-5)


def test_calibration_refuses_mismatched_channels(cohort_controller):
    from jexo.train.calibrate import calibrate_controller

    params, meta = cohort_controller
    calib, _ = biased_user(BIAS_M)
    wrong = dataclasses.replace(calib, windows=calib.windows[..., :14],
                                channels=calib.channels[:14])
    with pytest.raises(JexoError, match="channels"):
        calibrate_controller(params, meta, wrong)


def test_calibration_data_needs_strides_in_the_minutes(tmp_path):
    from jexo.data.examples import example_log
    from jexo.train.calibrate import calibration_data

    log = example_log("synthetic_level_and_stairs")
    with pytest.raises(JexoError, match="no complete stride in the first"):
        calibration_data(log, names.CHANNELS, minutes=0.02)  # 1.2 s: no landing yet
    with pytest.raises(JexoError, match="no log of controller condition 'assist'"):
        calibration_data(log, names.CHANNELS, minutes=2.0, controller="assist")
    data, record = calibration_data(log, names.CHANNELS, minutes=0.25)
    assert record["minutes"] == 0.25 and record["end_s"] == pytest.approx(15.0, abs=0.02)
    assert record["logs"] == [str(log)] and len(data) == record["windows"] > 0
    assert data.time.max() <= record["end_s"]


def test_jexo_calibrate_writes_a_calibrated_run_and_never_overwrites_one(cohort_controller,
                                                                         tmp_path, capsys):
    import json

    from jexo.cli import main
    from jexo.data.examples import example_log
    from jexo.models.artefact import load_artefact, save_artefact

    params, meta = cohort_controller
    save_artefact(tmp_path / "cohort", params, meta)
    log = example_log("synthetic_level_and_stairs")
    argv = ["calibrate", "--model", str(tmp_path / "cohort"), "--data", str(log),
            "--minutes", "0.2", "--out", str(tmp_path / "user")]
    assert main(argv) == 0
    _, calibrated = load_artefact(tmp_path / "user")
    assert calibrated.calibration["logs"] == [str(log)]
    assert calibrated.calibration["minutes"] == 0.2
    (span_log, start, end), = calibrated.calibration["spans"]
    assert span_log == str(log) and start == pytest.approx(0.0, abs=0.02)
    assert end == pytest.approx(12.0, abs=0.02)
    report = json.loads((tmp_path / "user" / "calibration_report.json").read_text())
    assert report["method"] == "ridge" and report["windows"] > 0
    assert main(argv) == 2  # the user's artefact is kept ...
    assert "already holds a controller; pass --force" in capsys.readouterr().err
    assert main([*argv, "--method", "bias", "--force"]) == 0  # ... unless asked
    assert load_artefact(tmp_path / "user")[1].calibration["method"] == "bias"
    missing = ["calibrate", "--model", str(tmp_path / "nothing"), "--data", str(log),
               "--out", str(tmp_path / "other")]
    assert main(missing) == 2

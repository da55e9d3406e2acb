"""Per-subject metrics against errors the test injects, their pooling back to the overall
MAE, and the hold-out of a calibrated controller's own calibration windows."""

from __future__ import annotations

from types import SimpleNamespace

import jax
import numpy as np
import pytest

from jexo.data.dataset import Dataset
from jexo.errors import JexoError
from jexo.evaluate import evaluate, format_per_subject_table
from jexo.evaluate.holdout import calibration_rows
from jexo.evaluate.per_subject import per_subject
from jexo.evaluate.subjects import Subject
from jexo.models.artefact import init_controller_params
from jexo.names import CHANNELS, FEATURES, TRIAL_CONDITIONS
from jexo.train.config import preset

STEP_L, STEP_R = FEATURES.index("step_length_l"), FEATURES.index("step_length_r")


def small_dataset(subjects=("S01", "S02"), trials_per_subject=2, seconds=4.0, seed=0):
    """Windows every 50 ms of level walking; step lengths 0.50 (left) and 0.40 m (right)."""
    rng = np.random.default_rng(seed)
    parts = {k: [] for k in ("time", "subject", "trial")}
    trials = []
    for s, _ in enumerate(subjects):
        for k in range(trials_per_subject):
            time = np.arange(0.29, seconds, 0.05)
            parts["time"].append(time)
            parts["subject"].append(np.full(len(time), s))
            parts["trial"].append(np.full(len(time), len(trials)))
            trials.append(f"s{s}_walk{k}")
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    n = len(arrays["time"])
    features = rng.uniform(-0.5, 0.5, (n, len(FEATURES))).astype(np.float32)
    features[:, STEP_L], features[:, STEP_R] = 0.50, 0.40
    return Dataset(windows=rng.normal(size=(n, 30, len(CHANNELS))).astype(np.float32),
                   features=features, kinematics=rng.normal(size=(n, 8)).astype(np.float32),
                   time=arrays["time"], subject=arrays["subject"].astype(np.int32),
                   condition=np.full(n, TRIAL_CONDITIONS.index("level"), np.int32),
                   controller=np.zeros(n, np.int32), trial=arrays["trial"].astype(np.int32),
                   subjects=tuple(subjects), trials=tuple(trials))


def banded_dataset():
    """small_dataset's walking at known walking speeds [m/s]: S01 at 0.14 and 0.19, S02 at
    0.40 slowing to 0.15 after 2 s, and at 0.10. Labels v_l = v_r = speed / (2 x 1.07)."""
    data = small_dataset()
    speed = np.select([data.trial == 0, data.trial == 1, (data.trial == 2) & (data.time < 2.0),
                       data.trial == 2], [0.14, 0.19, 0.40, 0.15], 0.10)
    for side in "lr":
        data.features[:, FEATURES.index(f"step_velocity_{side}")] = speed / (2 * 1.07)
    return data, speed


def test_speed_bands_keep_the_windows_walked_at_that_speed():
    from jexo.evaluate.walking import level_walking, walking_speed_m_s

    data, speed = banded_dataset()
    np.testing.assert_allclose(walking_speed_m_s(data.features), speed, rtol=1e-6)
    walking = level_walking(data, max_windows_per_subject=None, min_run_windows=1,
                            speed_band=(0.125, 0.205))
    inside = (speed >= 0.125) & (speed < 0.205)
    assert len(walking) == inside.sum()
    np.testing.assert_array_equal(np.sort(walking.time), np.sort(data.time[inside]))
    assert walking.run.max() + 1 == 3  # 0.14, 0.19, and the slowed half of the 0.40 walk
    assert walking.time[walking.run == 2].min() >= 2.0
    with pytest.raises(ValueError, match="0.9-1 m/s"):
        level_walking(data, speed_band=(0.9, 1.0))


def test_command_response_by_speed_is_the_response_on_each_band_alone(random_controller):
    from jexo.evaluate import command_response, command_response_by_speed
    from jexo.evaluate.tables import format_command_response_rows

    data, speed = banded_dataset()
    options = dict(sweeps=("step_length",), n_samples=4, max_windows_per_subject=None)
    by_speed = command_response_by_speed(random_controller, data,
                                         bands={"paper": (0.125, 0.205), "fast": (0.9, 1.0)},
                                         **options)
    assert "skipped" in by_speed["fast"] and "step_length" not in by_speed["fast"]
    # S02 walks this band for a few seconds only: left out (named), not measured as NaN.
    band = by_speed["paper"]
    assert set(band["settings"]["left_out"]) == {"S02"}
    assert band["settings"]["subjects"] == ["S01"]
    inside = np.flatnonzero((speed >= 0.125) & (speed < 0.205) & (data.subject == 0))
    alone = command_response(random_controller, data.select(inside), **options)
    assert band["settings"]["windows"] == len(inside)
    assert band["settings"]["speed_band_m_s"] == [0.125, 0.205]
    np.testing.assert_equal(band["step_length"], alone["step_length"])
    table = format_command_response_rows([("all", alone), *by_speed.items()])
    assert "paper" in table and "not measured" in table and "left out S02" in table


@pytest.fixture(scope="module")
def random_controller():
    config = preset("tiny")
    params = init_controller_params(jax.random.key(0), config.fem, config.cpm, members=2)
    return params, SimpleNamespace(fem=config.fem, cpm=config.cpm)


def test_per_subject_finds_the_bias_and_coverage_the_test_injects():
    data = small_dataset()
    true = data.features.astype(np.float64)
    bias = np.where(data.subject == 0, 0.03, -0.05)[:, None]  # per subject, every feature
    # sigma puts the error inside 2 sigma for S01 (|e| = 1.5 sigma), outside for S02 (3 sigma)
    sigma = np.where(data.subject == 0, 0.03 / 1.5, 0.05 / 3.0)[:, None] * np.ones_like(true)
    pred = {"mu_f": true + bias, "sigma_f": sigma}
    result = per_subject(pred, data, {"S01": Subject(1.62, 0.38, 0.39)})
    assert set(result) == {"S01", "S02"}
    for name, b, cov in (("S01", 0.03, 1.0), ("S02", -0.05, 0.0)):
        r = result[name]
        assert r["windows"] == int((data.subject == data.subjects.index(name)).sum())
        for value in r["fem_bias"].values():
            assert value == pytest.approx(b, abs=1e-6)
        for value in r["fem_mae"].values():
            assert value == pytest.approx(abs(b), abs=1e-6)
        assert r["fem_coverage_2sigma"] == cov
        assert r["step_length_l_m"] == pytest.approx(0.50)
        assert r["step_length_r_m"] == pytest.approx(0.40)
        assert r["step_length_ratio"] == pytest.approx(1.25)
    assert result["S01"]["height_m"] == 1.62 and result["S02"]["height_m"] is None


def test_per_subject_metrics_pool_back_to_the_overall_ones(random_controller):
    data = small_dataset(subjects=("S01", "S02", "S03"), trials_per_subject=1)
    result = evaluate(random_controller, data, n_samples=4, max_windows=None,
                      per_subject=True, subjects={"S02": Subject(1.9, 0.45, 0.46)})
    subjects = result["per_subject"]["subjects"]
    weights = np.array([r["windows"] for r in subjects.values()])
    assert weights.sum() == len(data)
    for feature, overall in result["fem_mae"].items():
        pooled = np.array([r["fem_mae"][feature] for r in subjects.values()]) @ weights
        assert pooled / weights.sum() == pytest.approx(overall, rel=1e-9)
    length = result["per_subject"]["spread"]["step_length"]
    assert length["best"] <= length["mean"] <= length["worst"]
    table = format_per_subject_table(result["per_subject"])
    assert "S02" in table and "1.90" in table and "worst / best" in table


def test_calibration_windows_are_never_test_data(random_controller):
    data = small_dataset()
    record = {"user": "S01", "minutes": 0.05, "logs": ["/logs/S01/s0_walk0.csv"],
              "spans": [["/logs/S01/s0_walk0.csv", 0.0, 2.0]]}
    drop = calibration_rows(data, record)
    # Independent of the code: the user's first trial, windows with a sample before 2.0 s.
    expected = (data.trial == 0) & (data.time - 0.29 <= 2.0)
    np.testing.assert_array_equal(drop, expected)
    assert drop.sum() > 0 and not drop[data.subject == 1].any()

    params, meta = random_controller
    calibrated = SimpleNamespace(fem=meta.fem, cpm=meta.cpm, calibration=record)
    result = evaluate((params, calibrated), data, n_samples=4, max_windows=None)
    assert result["data"]["windows"] == len(data) - expected.sum()
    assert result["data"]["calibration_excluded"]["windows_excluded"] == expected.sum()
    assert "calibration_excluded" not in evaluate(random_controller, data, n_samples=4,
                                                  max_windows=None)["data"]

    # A test set that is all calibration data is refused, naming why.
    only_user = data.select(data.subject == 0)
    everything = {**record, "spans": [[f"{t}.csv", 0.0, 60.0] for t in data.trials[:2]]}
    with pytest.raises(JexoError, match="calibration data of user 'S01'"):
        evaluate((params, SimpleNamespace(fem=meta.fem, cpm=meta.cpm,
                                          calibration=everything)), only_user, n_samples=4)
    with pytest.raises(JexoError, match="malformed"):
        calibration_rows(data, {"user": "S01"})

"""The whole pipeline on constructed walks and on the bundled real walk."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from _logs import META, strike_times, write_walk

import jexo
from jexo import cli, names
from jexo.data.dataset import load_dataset
from jexo.data.log import make_trial, read_trial, write_trial
from jexo.data.pipeline import PipelineConfig, process_trial

WALK = dict(stride_s=1.2, first_strike_s=0.25, amplitude=0.32)
DURATION_S = 4.0
REAL_WALK = Path(jexo.__file__).parent / "data" / "examples" / "real_walk_1p35ms.csv"


@pytest.fixture(scope="module")
def walk_file(tmp_path_factory):
    path, cols = write_walk(tmp_path_factory.mktemp("walk") / "walk.csv", DURATION_S, **WALK)
    return path, cols


def test_constructed_walk_end_to_end(walk_file):
    path, _ = walk_file
    p = process_trial(read_trial(path))
    assert p.event_source == "load"
    np.testing.assert_allclose(np.diff(p.time), 0.01, atol=1e-9)
    assert p.channels.shape == (len(p.time), 15) and p.features.shape == (len(p.time), 12)
    assert p.kinematics.shape == (len(p.time), 8)

    strikes = {leg: strike_times(DURATION_S, WALK["stride_s"], WALK["first_strike_s"], leg)
               for leg in names.SIDES}
    np.testing.assert_allclose(p.heel_strikes["l"], strikes["l"], atol=1e-5)
    np.testing.assert_allclose(p.heel_strikes["r"], strikes["r"], atol=1e-5)
    step = 2 * 0.79 * np.sin(WALK["amplitude"])
    assert len(p.strides) == len(strikes["l"]) - 1 + len(strikes["r"]) - 1
    for s in p.strides:
        assert s.step_length_m == pytest.approx(step, abs=3e-4)

    # Valid exactly where both legs are inside complete strides.
    found = p.heel_strikes
    inside_l = (p.time >= found["l"][0]) & (p.time < found["l"][-1])
    inside_r = (p.time >= found["r"][0]) & (p.time < found["r"][-1])
    np.testing.assert_array_equal(p.valid, inside_l & inside_r)
    length = p.features[:, names.feature_index("step_length_r")]
    np.testing.assert_allclose(length[p.valid], step, atol=3e-4)

    # Velocities were derived (the log has none): the analytic hip velocity.
    omega = 2 * np.pi / WALK["stride_s"]
    dhip_l = -WALK["amplitude"] * omega * np.sin(omega * (p.time - WALK["first_strike_s"]))
    j = names.OUTPUTS.index("dhip_l")
    np.testing.assert_allclose(p.kinematics[1:-1, j], dhip_l[1:-1], atol=0.01)
    # The channel is the float32 window's interpolation of the same derived velocities.
    np.testing.assert_allclose(p.channels[:, names.CHANNELS.index("dhip_l")],
                               p.kinematics[:, j], rtol=1e-6, atol=2e-6)


def test_marked_events_take_precedence(tmp_path, walk_file):
    path, cols = walk_file
    marks = {}
    for leg in names.SIDES:
        strikes = strike_times(DURATION_S, WALK["stride_s"], WALK["first_strike_s"], leg)
        marks[f"heel_strike_{leg}"] = np.isin(np.arange(len(cols["time"])),
                                              np.searchsorted(cols["time"], strikes)) * 1.0
    meta = {k: v for k, v in read_trial(path).meta.items() if k != "trial"}
    marked = write_trial(tmp_path / "marked.csv", {**cols, **marks}, meta)
    p = process_trial(read_trial(marked))
    assert p.event_source == "marks"
    np.testing.assert_allclose(p.heel_strikes["l"], strikes_l := strike_times(
        DURATION_S, WALK["stride_s"], WALK["first_strike_s"], "l"), atol=0.004)
    assert len(p.heel_strikes["l"]) == len(strikes_l)
    from_load = process_trial(read_trial(marked), PipelineConfig(event_source="load"))
    assert from_load.event_source == "load"


def test_dataset_windows_and_labels(tmp_path):
    for subject, seed in (("s02", 1), ("s01", 2)):
        write_walk(tmp_path / subject / "walk.csv", DURATION_S, seed=seed,
                   meta={"subject_id": subject, "trial_condition": "ramp_up"}, **WALK)
    data = load_dataset(tmp_path)
    assert data.subjects == ("s01", "s02") and len(data.trials) == 2
    assert data.windows.shape[1:] == (30, 15) and data.windows.dtype == np.float32
    assert data.features.shape == (len(data), 12) and data.kinematics.shape == (len(data), 8)
    assert np.all(np.isfinite(data.features))
    assert set(data.condition) == {names.TRIAL_CONDITIONS.index("ramp_up")}

    # Reference: the windows of trial 0 by a plain loop over its processed samples.
    p = process_trial(read_trial(sorted(tmp_path.rglob("*.csv"))[0]))
    rows = np.flatnonzero(data.trial == 0)
    ends = [e for e in range(29, len(p.time), 5) if p.valid[e]]
    assert len(rows) == len(ends) > 0
    for row, end in zip(rows, ends, strict=True):
        np.testing.assert_allclose(data.windows[row], p.channels[end - 29:end + 1], rtol=1e-6)
        np.testing.assert_allclose(data.features[row], p.features[end], rtol=1e-6)
        np.testing.assert_allclose(data.kinematics[row], p.kinematics[end], rtol=1e-6)
        assert data.time[row] == p.time[end]
    assert np.all(data.subject[rows] == data.subjects.index(p.meta["subject_id"]))
    assert len(data.select(data.subject_rows(["s02"]))) == np.sum(data.subject == 1)


def test_real_walk_heel_strikes_and_step_length():
    # The LocoMuJoCo recording spans 1.0 s at 500 Hz (~92 % of one gait cycle; see
    # scripts/convert_locomujoco.py): one left heel strike and no complete stride.
    trial = read_trial(REAL_WALK)
    marked = process_trial(trial)
    from_load = process_trial(trial, PipelineConfig(event_source="load"))
    assert marked.event_source == "marks"
    assert len(marked.heel_strikes["l"]) == len(from_load.heel_strikes["l"]) == 1
    # The synthesised foot plate lags the marked contact by part of the loading response.
    lag = from_load.heel_strikes["l"][0] - marked.heel_strikes["l"][0]
    assert 0 <= lag < 0.04
    for landing in marked.landings + from_load.landings:
        assert 0.6 < landing.step_length_m < 0.8  # 1.35 m/s: steps of about 0.7 m
        assert abs(landing.step_height_m) < 0.03  # level ground
    # The right foot lands at the very start (it is ahead by a step, loaded from sample 0).
    dx0 = marked.channels[0, names.CHANNELS.index("foot_dx")]
    assert -0.8 < dx0 < -0.6
    assert marked.strides == [] and not marked.valid.any()


def test_cli_inspect_json(tmp_path, capsys, walk_file):
    out = tmp_path / "summary.json"
    assert cli.main(["inspect", str(walk_file[0]), "--json", str(out)]) == 0
    table = capsys.readouterr().out
    summary = json.loads(out.read_text())
    assert summary["complete_strides"] == {"l": 3, "r": 2}
    assert len(summary["strides"]) == 5
    assert f"{summary['strides'][0]['step_length_m']:.3f}" in table


def test_in_memory_trial_gives_what_the_file_gives(tmp_path):
    # Strikes off the 100 Hz grid, so that the file's rounding moves no sample across one.
    path, cols = write_walk(tmp_path / "walk.csv", DURATION_S, **dict(WALK, first_strike_s=0.2537))
    from_file = process_trial(read_trial(path))
    in_memory = process_trial(make_trial(cols, META, name="walk"))
    np.testing.assert_allclose(in_memory.features, from_file.features, atol=1e-5)
    # Derived velocities feel the file's 1 us time rounding most: (1e-6 rad) / (0.02 s).
    np.testing.assert_allclose(in_memory.channels, from_file.channels, atol=2e-4)


SOURCE = Path("/work/shared/data/locomujoco_walk_1p35ms_100hz.csv")


@pytest.mark.skipif(not SOURCE.is_file(), reason="the LocoMuJoCo source is not on this machine")
def test_bundled_real_walk_is_what_the_converter_writes(tmp_path):
    script = Path(__file__).parents[1] / "scripts" / "convert_locomujoco.py"
    spec = importlib.util.spec_from_file_location("convert_locomujoco", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.main([str(SOURCE), str(tmp_path / "real_walk_1p35ms.csv")])
    for suffix in (".csv", ".json"):
        fresh = (tmp_path / "real_walk_1p35ms").with_suffix(suffix).read_bytes()
        assert fresh == REAL_WALK.with_suffix(suffix).read_bytes()

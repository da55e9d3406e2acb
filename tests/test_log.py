"""The log format: round trip, determinism, and every validation error on a broken file."""

import json

import numpy as np
import pytest
from _logs import META, drop_column, replace_cell, write_walk

from jexo import cli, names
from jexo.data.log import read_trial, sidecar_path, write_trial
from jexo.errors import LogFormatError


def test_round_trip_keeps_values_and_fills_sidecar_defaults(tmp_path):
    path, cols = write_walk(tmp_path / "walk.csv", duration_s=1.0)
    trial = read_trial(path)
    assert set(trial.columns) == set(cols)
    for name, values in cols.items():
        # time to 1 us, the rest to 7 significant digits
        np.testing.assert_allclose(trial.columns[name], values, rtol=1e-6, atol=1e-6)
    assert trial.meta["thigh_length_m"] == 0.39 and trial.meta["shank_length_m"] == 0.40
    assert trial.meta["trial"] == "walk" and trial.meta["format_version"] == 1
    assert trial.meta["body_mass_kg"] is None
    header = path.read_text().splitlines()[0].split(",")
    assert header == [c for c in names.LOG_COLUMNS if c in cols]


def test_same_input_gives_identical_bytes(tmp_path):
    a, _ = write_walk(tmp_path / "a" / "walk.csv", duration_s=1.0, seed=3)
    b, _ = write_walk(tmp_path / "b" / "walk.csv", duration_s=1.0, seed=3)
    assert a.read_bytes() == b.read_bytes()
    assert sidecar_path(a).read_bytes() == sidecar_path(b).read_bytes()


def _break_csv(how):
    def apply(path):
        if how == "missing column":
            drop_column(path, "knee_r")
        elif how == "non-numeric":
            replace_cell(path, 8, "hip_r", "abc")
        elif how == "nan":
            replace_cell(path, 8, "tau_knee_l", "nan")
        elif how == "inf":
            replace_cell(path, 8, "fsr_l", "inf")
        elif how == "time not increasing":
            lines = path.read_text().splitlines()
            replace_cell(path, 8, "time", lines[6].split(",")[0])
        elif how == "gap":
            lines = path.read_text().splitlines()
            del lines[8:58]  # 50 rows (~0.15 s) after line 8
            path.write_text("\n".join(lines) + "\n")
        elif how == "degrees":
            replace_cell(path, 8, "knee_l", "45.0")
        elif how == "negative load":
            replace_cell(path, 8, "fsr_r", "-3.5")
        elif how == "ragged row":
            lines = path.read_text().splitlines()
            lines[7] += ",1.0"
            path.write_text("\n".join(lines) + "\n")
    return apply


@pytest.mark.parametrize("how, words", [
    ("missing column", ["column 'knee_r'", "missing"]),
    ("non-numeric", ["line 8", "column 'hip_r'", "'abc'", "not a number"]),
    ("nan", ["line 8", "column 'tau_knee_l'", "not finite"]),
    ("inf", ["line 8", "column 'fsr_l'", "not finite"]),
    ("time not increasing", ["line 8", "column 'time'", "does not increase"]),
    ("gap", ["line 9", "column 'time'", "gap"]),
    ("degrees", ["line 8", "column 'knee_l'", "outside", "degrees instead of radians"]),
    ("negative load", ["line 8", "column 'fsr_r'", "negative"]),
    ("ragged row", ["line 8", "fields"]),
])
def test_broken_csv_is_refused_naming_file_column_and_line(tmp_path, how, words):
    path, _ = write_walk(tmp_path / "walk.csv", duration_s=1.0)
    _break_csv(how)(path)
    with pytest.raises(LogFormatError) as err:
        read_trial(path)
    message = str(err.value)
    assert str(path) in message
    for word in words:
        assert word in message


@pytest.mark.parametrize("edit, words", [
    (lambda m: m.pop("subject_id"), ["missing field 'subject_id'"]),
    (lambda m: m.update(thigh_length_m="0.39"), ["field 'thigh_length_m'", "number"]),
    (lambda m: m.update(body_mass_kg=True), ["field 'body_mass_kg'"]),
    (lambda m: m.update(trial_condition="treadmill"), ["field 'trial_condition'",
                                                        "stairs_up"]),
    (lambda m: m.update(controller_condition="zero"), ["field 'controller_condition'"]),
    (lambda m: m.update(trial="other_walk"), ["field 'trial'", "'other_walk'", "'walk'"]),
    (lambda m: m.update(nominal_rate_hz=100), ["field 'nominal_rate_hz'", "100 Hz",
                                               "samples come at"]),
    (lambda m: m.update(shank_length_m=400), ["field 'shank_length_m'", "metres"]),
    (lambda m: m.update(format_version=2), ["field 'format_version'"]),
])
def test_mismatched_sidecar_is_refused_naming_the_field(tmp_path, edit, words):
    path, _ = write_walk(tmp_path / "walk.csv", duration_s=1.0)
    meta = json.loads(sidecar_path(path).read_text())
    edit(meta)
    sidecar_path(path).write_text(json.dumps(meta))
    with pytest.raises(LogFormatError) as err:
        read_trial(path)
    assert "walk.json" in str(err.value)
    for word in words:
        assert word in str(err.value)


def test_missing_or_unparsable_sidecar_is_refused(tmp_path):
    path, _ = write_walk(tmp_path / "walk.csv", duration_s=1.0)
    sidecar_path(path).write_text("{not json")
    with pytest.raises(LogFormatError, match="not valid JSON"):
        read_trial(path)
    sidecar_path(path).unlink()
    with pytest.raises(LogFormatError, match="missing sidecar walk.json"):
        read_trial(path)


def test_write_refuses_what_read_would_refuse(tmp_path):
    t = np.arange(10) / 333.0
    cols = {c: np.zeros(10) for c in names.LOG_REQUIRED_COLUMNS} | {"time": t}
    cols["hip_l"] = np.full(10, 100.0)  # degrees
    with pytest.raises(LogFormatError, match="row 0, column 'hip_l'"):
        write_trial(tmp_path / "x.csv", cols, META)
    assert not (tmp_path / "x.csv").exists()


def test_cli_inspect_exits_nonzero_with_the_named_error(tmp_path, capsys):
    path, _ = write_walk(tmp_path / "walk.csv", duration_s=1.0)
    replace_cell(path, 5, "trunk", "x")
    assert cli.main(["inspect", str(path)]) == 2
    err = capsys.readouterr().err
    assert "line 5, column 'trunk'" in err and "Traceback" not in err

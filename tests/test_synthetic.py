"""Synthetic gait: realism against real walking, labels recovered by the pipeline, the
sensor channels' plausibility, reproducibility, and the intent API for simulation."""

from __future__ import annotations

import filecmp
from pathlib import Path

import numpy as np
import pytest

from jexo.data.examples import example_log
from jexo.data.kinematics import ankle_position
from jexo.data.log import read_trial, write_trial
from jexo.data.pipeline import process_trial
from jexo.data.synthetic import realism
from jexo.data.synthetic.generate import (
    TrialSpec,
    generate_cohort,
    generate_trial,
    write_example,
)
from jexo.data.synthetic.intent import intended_gait, true_strides
from jexo.data.synthetic.sensors import EXO_MASS_KG, GRAVITY
from jexo.data.synthetic.subjects import (
    make_subject,
    sample_cohort,
    sample_subjects,
    step_length_ratio,
)
from jexo.data.synthetic.terrain import LEVEL, Segment, ramp, stairs

REFERENCE = Path("/work/shared/data/locomujoco_walk_1p35ms_100hz.csv")
if not REFERENCE.is_file():  # a fresh clone beside its shared data
    REFERENCE = Path(__file__).resolve().parents[2] / "shared/data" / REFERENCE.name


@pytest.fixture(scope="module")
def cohort():
    return sample_subjects(5, 11)


@pytest.mark.skipif(not REFERENCE.is_file(), reason="real reference recording not available")
@pytest.mark.parametrize("draw", [lambda: sample_subjects(5, 11),
                                  lambda: sample_cohort(9, 1)],  # the README's cohort
                         ids=["five_subjects_seed_11", "default_cohort_9_seed_1"])
def test_level_walking_matches_real_gait(draw):
    """The cohort mean at the recording's 1.35 m/s against the one real walker recorded.

    One walker is not the average walker: the normative mean of real walkers at this speed
    (Schwartz et al. 2008, "free": dimensionless speed 0.43 +- 0.03, the recording's 0.45 for a
    1.75 m adult) correlates with the recording at only r_real (knee 0.92, hip 0.96). The
    generated mean is held to that normative mean at r >= 0.95 (tests/test_gait_norms.py), so
    it may lie up to that angle further from the recording: a correlation is the cosine of the
    angle between two centred curves, and angles add at most, so r >= cos(arccos(r_real) +
    arccos(0.95)) (knee 0.75, hip 0.81). A broken shape or a phase shift of a tenth of the
    cycle falls below it; the ROM ratio catches a wrong amplitude.
    """
    from jexo.data.synthetic.normative import load_groups

    report = realism.level_report(REFERENCE, draw(), seed=3)
    real = report["curves"]["real"]
    free = load_groups()["free"]
    for joint in ("hip", "knee"):
        recorded = np.degrees(0.5 * (real[f"{joint}_l"] + real[f"{joint}_r"]))
        ok = np.isfinite(recorded)
        normative = np.interp(real["phase"][ok], free["phase"], free[f"{joint}_mean"])
        r_real = np.corrcoef(recorded[ok], normative)[0, 1]
        floor = np.cos(np.arccos(r_real) + np.arccos(0.95))
        assert report[joint]["r"] >= floor, (joint, report[joint], r_real, floor)
        assert 0.8 <= report[joint]["rom_ratio"] <= 1.2, (joint, report[joint])
    assert abs(report["contralateral_strike_pct"] - 50.0) < 3.0
    assert realism.TOE_OFF_PCT[0] <= report["toe_off_pct"] <= realism.TOE_OFF_PCT[1]
    lo, hi = realism.DOUBLE_SUPPORT_PCT
    assert lo <= report["double_support_pct"] <= hi
    assert abs(report["stride_time_s"] / report["real_stride_time_s"] - 1.0) < 0.2


def test_reference_time_base_is_recovered():
    if not REFERENCE.is_file():
        pytest.skip("real reference recording not available")
    real = realism.load_reference(REFERENCE)
    assert real["time_scale"] == pytest.approx(0.2, abs=0.002)  # 500 Hz, not 100 Hz
    assert 0.9 < real["stride_time_s"] < 1.25  # a 1.35 m/s stride, not a 5 s one


def test_stairs_and_ramps_within_published_ranges(cohort):
    rom = realism.terrain_rom(cohort[:3], seed=1)
    for terrain, ranges in realism.PUBLISHED_ROM_DEG.items():
        for joint, (lo, hi) in ranges.items():
            assert lo <= rom[terrain][joint] <= hi, (terrain, joint, rom[terrain])
    # Protopapadaki et al. 2007: hip ROM much larger ascending than descending.
    assert rom["stairs_up"]["hip"] - rom["stairs_down"]["hip"] > 15
    # McIntosh et al. 2006: hip flexion at heel strike grows from -10 to +10 deg; knee
    # flexion at heel strike grows walking up (not down); downhill loads a flexed knee.
    hip_contact = [rom[k]["hip_contact"] for k in ("ramp_down_10deg", "level", "ramp_up_10deg")]
    assert hip_contact[0] < hip_contact[1] < hip_contact[2]
    assert rom["ramp_up_10deg"]["knee_contact"] > rom["level"]["knee_contact"] + 5
    assert rom["ramp_down_10deg"]["knee_contact"] < rom["level"]["knee_contact"] + 5
    assert rom["ramp_down_10deg"]["knee_loading"] > rom["level"]["knee_loading"] + 5


def _matched(recovered, truth):
    """Pairs (recovered stride, true stride) of the same leg and landing."""
    pairs = []
    for s in recovered:
        same_leg = [t for t in truth if t["leg"] == s.leg]
        best = min(same_leg, key=lambda t: abs(t["end_s"] - s.end_s))
        if abs(best["end_s"] - s.end_s) < 0.1:
            pairs.append((s, best))
    return pairs


@pytest.mark.parametrize("controller", ["transparent", "assist"])
def test_pipeline_recovers_the_generated_features(tmp_path, controller):
    subject = sample_subjects(2, 5)[1]
    spec = TrialSpec("mixed_test", "mixed", (
        Segment(6.0, LEVEL, 0.19), Segment(6.0, LEVEL, 1.1), Segment(5.0, stairs(0.16), 0.5),
        Segment(4.0, LEVEL, 0.8), Segment(5.0, stairs(-0.16), 0.55), Segment(4.0, LEVEL, 0.8)))
    cols, meta, truth = generate_trial(subject, spec, controller, np.random.default_rng(7))
    processed = process_trial(read_trial(write_trial(tmp_path / "t.csv", cols, meta)))
    true = true_strides(subject, truth["motion_at"], truth)
    pairs = _matched(processed.strides, true)
    assert len(pairs) >= len(true) - 2  # every complete stride is found
    length = np.array([s.step_length_m - t["step_length_m"] for s, t in pairs])
    assert np.mean(np.abs(length)) < 0.01 and np.max(np.abs(length)) < 0.02
    on_stairs = [(s, t) for s, t in pairs if abs(t["step_height_m"]) > 0.08]
    assert len(on_stairs) >= 8
    height = np.array([s.step_height_m - t["step_height_m"] for s, t in on_stairs])
    assert np.mean(np.abs(height)) < 0.01 and np.max(np.abs(height)) < 0.02
    velocity = np.array([s.step_velocity_m_s - t["step_velocity_m_s"] for s, t in pairs])
    clearance = np.array([s.step_clearance_m - t["step_clearance_m"] for s, t in pairs])
    assert np.mean(np.abs(velocity)) < 0.02 and np.mean(np.abs(clearance)) < 0.01


def test_true_features_follow_the_intent():
    subject = make_subject("A", variability=0.0)
    riser = 0.17
    gait = intended_gait(subject, [Segment(8.0, LEVEL, 1.0), Segment(6.0, stairs(riser), 0.5),
                                   Segment(8.0, LEVEL, 1.0, step_length_m=0.34)], 200.0, 0)
    strides = gait["strides"]
    level = [s for s in strides if 2.0 < s["end_s"] < 7.5]
    up = [s for s in strides if 9.5 < s["end_s"] < 13.0]
    short = [s for s in strides if 16.0 < s["end_s"] < 21.5]
    # The planner realises the intended landing step length at the ankles (the angles are
    # smoothed over ~12 ms, so a landing's FK falls up to ~1.5 cm short of the foothold).
    assert np.mean([s["step_length_m"] for s in short]) == pytest.approx(0.34, abs=0.015)
    assert np.mean([s["step_length_m"] for s in level]) > 0.45
    assert all(abs(s["step_height_m"] - riser) < 0.015 for s in up)
    assert all(abs(s["step_length_m"] - 0.28) < 0.015 for s in up)
    assert all(abs(s["step_height_m"]) < 0.03 for s in level + short)
    # Clearance above the stance ankle: the default level clearance, and more than a riser.
    assert all(0.06 < s["step_clearance_m"] < 0.16 for s in level)
    assert all(s["step_clearance_m"] > riser + 0.03 for s in up)


def test_intended_gait_is_consistent_for_simulation():
    subject = sample_subjects(1, 2)[0]
    g = intended_gait(subject, [Segment(10.0, LEVEL, 0.14, clearance_m=0.09),
                                Segment(6.0, LEVEL, 1.2, step_velocity_m_s=0.6)], 100.0, 4)
    n = len(g["time"])
    assert n == 1600 and np.allclose(np.diff(g["time"]), 0.01)
    for name in ("hip_l", "hip_r", "knee_l", "knee_r", "trunk", "dhip_l", "dknee_r"):
        assert g[name].shape == (n,) and np.all(np.isfinite(g[name]))
    assert np.allclose(g["dknee_l"], np.gradient(g["knee_l"], g["time"]))
    assert g["features"].shape == (n, 12)
    # At least one foot is always on the ground; both in double support.
    assert np.all(g["contact_l"] | g["contact_r"])
    assert 0.1 < np.mean(g["contact_l"] & g["contact_r"]) < 0.5
    # The FK of the returned angles puts the stance foot still on the ground.
    x, z = ankle_position(g["hip_l"], g["knee_l"], g["trunk"], subject.thigh_length_m,
                          subject.shank_length_m)
    world_x, world_z = g["pelvis_x"] + x, g["pelvis_z"] + z
    flat = g["contact_l"] & (g["phase_l"] > 20) & (g["phase_l"] < 35)
    stride = np.searchsorted(g["heel_strikes"]["l"], g["time"][flat])
    for k in np.unique(stride):
        assert np.ptp(world_x[flat][stride == k]) < 0.005
        assert np.ptp(world_z[flat][stride == k]) < 0.005
    slow = [s for s in g["strides"] if s["end_s"] < 9.5]
    fast = [s for s in g["strides"] if s["start_s"] > 11.0]
    assert np.mean([s["step_clearance_m"] for s in slow]) == pytest.approx(0.09, abs=0.01)
    assert np.mean([s["step_velocity_m_s"] for s in fast]) == pytest.approx(0.6, abs=0.03)
    # ~0.14 m/s: the extrapolated cadence gives ~3.5-4 s strides (the paper: ~3 s).
    assert 2.5 < np.mean([s["end_s"] - s["start_s"] for s in slow]) < 4.5


def test_sensor_channels_are_plausible():
    subject = sample_subjects(1, 9)[0]
    spec = TrialSpec("level", "level", (Segment(20.0, LEVEL, 1.0),))
    data = {c: generate_trial(subject, spec, c, np.random.default_rng(1))
            for c in ("transparent", "assist")}
    cols, _, truth = data["transparent"]
    t = cols["time"]
    dt = np.diff(t)
    assert abs(1.0 / np.median(dt) - 333.0) < 2.0 and 2e-5 < np.std(dt) < 5e-4
    assert np.all(dt > 0)
    for joint in ("hip_l", "hip_r"):
        assert np.radians(-40) < cols[joint].min() and cols[joint].max() < np.radians(60)
    for joint in ("knee_l", "knee_r"):
        assert cols[joint].min() > np.radians(-2) and cols[joint].max() < np.radians(75)
        assert np.abs(cols["d" + joint]).max() < 10.0  # rad/s, real walking peaks ~7
    assert np.radians(-5) < cols["trunk"].mean() < np.radians(20)
    # Foot plates carry body + exoskeleton weight; both loaded in double support.
    total = cols["fsr_l"] + cols["fsr_r"]
    weight = (subject.mass_kg + EXO_MASS_KG) * GRAVITY
    assert 0.75 * weight < np.median(total) < 1.25 * weight
    m = truth["motion_at"](t)
    double = m["contact_l"] & m["contact_r"]
    assert np.median(np.minimum(cols["fsr_l"], cols["fsr_r"])[double]) > 0.1 * weight
    # Interaction: small in transparency, assistive (negative power) with assistance.
    tau_t = np.concatenate([cols[f"tau_{j}"] for j in ("hip_l", "hip_r")])
    assert np.sqrt(np.mean(tau_t**2)) < 4.0
    a_cols = data["assist"][0]
    power = np.mean([a_cols[f"tau_hip_{s}"] * a_cols[f"dhip_{s}"] for s in "lr"])
    assert power < -0.5
    assert np.abs(a_cols["tau_knee_l"]).max() < 100.0


def test_same_seed_same_bytes_other_seed_other_files(tmp_path):
    kwargs = {"n_subjects": 1, "minutes": 0.6, "conditions": ("assist",)}
    a = generate_cohort(tmp_path / "a", seed=3, **kwargs)
    b = generate_cohort(tmp_path / "b", seed=3, workers=2, **kwargs)
    c = generate_cohort(tmp_path / "c", seed=4, **kwargs)
    assert [p.name for p in a] == [p.name for p in b] and len(a) >= 5
    for pa, pb in zip(a, b, strict=True):
        assert filecmp.cmp(pa, pb, shallow=False)
        assert filecmp.cmp(pa.with_suffix(".json"), pb.with_suffix(".json"), shallow=False)
    assert not filecmp.cmp(a[0], c[0], shallow=False)
    trial = read_trial(a[0])  # what was written reads back as a valid log
    assert trial.meta["subject_id"] == "S01" and trial.meta["controller_condition"] == "assist"


def test_default_cohort_spans_every_user():
    """Stratified: 9 subjects span 1.50-1.95 m and the styles' tails; every 4th walks with a
    hemiparetic step-length ratio in 1.08-1.40 (Patterson et al.), the others symmetric."""
    subjects = sample_cohort(9, 0)
    heights = np.sort([s.height_m for s in subjects])
    # One subject in each ninth of the range (a random draw leaves gaps and clusters).
    assert np.array_equal(np.floor((heights - 1.50) / 0.05).astype(int), np.arange(9))
    swing = [s.swing_scale for s in subjects]
    assert min(swing) < 1.0 - 1.5 * 0.08 and max(swing) > 1.0 + 1.5 * 0.08
    length = [s.step_length_scale for s in subjects]
    assert min(length) < 1.0 - 1.5 * 0.06 and max(length) > 1.0 + 1.5 * 0.06
    # Patterson's ratio from the plan's own rule (left step x (1 + a/2), right x (1 - a/2)).
    ratios = [(1 + abs(s.asymmetry) / 2) / (1 - abs(s.asymmetry) / 2) for s in subjects]
    assert ratios == pytest.approx([step_length_ratio(s) for s in subjects])
    assert all(1.08 <= ratios[i] <= 1.40 for i in (3, 7))
    assert all(r < 1.07 for i, r in enumerate(ratios) if i not in (3, 7))
    assert [s.id for s in sample_cohort(9, 0)] == [s.id for s in subjects]
    assert sample_cohort(9, 1)[0].height_m != subjects[0].height_m


def test_cohort_matches_the_paper():
    subjects = sample_subjects(400, 0)
    heights = np.array([s.height_m for s in subjects])
    masses = np.array([s.mass_kg for s in subjects])
    assert heights.mean() == pytest.approx(1.74, abs=0.01)
    assert heights.std() == pytest.approx(0.08, abs=0.01)
    assert masses.mean() == pytest.approx(70.0, abs=2.5)
    mean = make_subject("m", 1.74)
    assert mean.thigh_length_m == pytest.approx(0.39) and mean.shank_length_m == pytest.approx(0.4)
    assert len({s.id for s in subjects}) == 400


def test_bundled_example_is_current_and_mixes_level_and_stairs(tmp_path):
    shipped = example_log("synthetic_level_and_stairs")
    assert shipped.stat().st_size < 400_000
    fresh = write_example(tmp_path)
    assert filecmp.cmp(shipped, fresh, shallow=False)
    heights = [s.step_height_m for s in process_trial(read_trial(shipped)).strides]
    assert min(heights) < -0.1 and max(heights) > 0.14 and min(np.abs(heights)) < 0.02


def test_ramp_trial_has_the_slope():
    """On a ramp the landing is higher than on level ground by about l tan(incline): the
    footholds follow the slope; the landing step height (ankle to ankle) gains a little
    less uphill, where the trailing heel has risen more when the other foot lands
    (McIntosh et al. 2006: earlier heel rise uphill), and a little more downhill."""
    subject = make_subject("R", variability=0.0)
    level = intended_gait(subject, [Segment(12.0, LEVEL, 0.9)], 100.0, 0)
    offset = np.median([s["step_height_m"] for s in level["strides"] if s["start_s"] > 2.0])
    assert abs(offset) < 0.02
    for incline in (8.0, -8.0):
        g = intended_gait(subject, [Segment(12.0, ramp(incline), 0.9)], 100.0, 0)
        for s in (s for s in g["strides"] if s["start_s"] > 2.0):
            rise = s["step_length_m"] * np.tan(np.radians(incline))
            assert 0.6 <= (s["step_height_m"] - offset) / rise <= 1.2, (incline, s)


def test_cohort_protocol_gives_sane_descent_labels_and_every_condition(tmp_path):
    """Regression: stairs-down strides once looked mislabelled and ramp_down windowless.

    Through the whole path a user runs (generate_cohort -> CSV -> load_dataset): every trial
    condition has windows, and on stairs down every window's landing is lower (h < 0 on
    the flight, never a riser up), ahead (l > 0) and forward-moving (0 < v < 0.7 m/s).
    """
    from jexo import names
    from jexo.data.dataset import load_dataset

    generate_cohort(tmp_path, n_subjects=1, seed=3, minutes=2.0, conditions=("transparent",))
    data = load_dataset(tmp_path)
    counts = np.bincount(data.condition, minlength=len(names.TRIAL_CONDITIONS))
    assert np.all(counts > 50), dict(zip(names.TRIAL_CONDITIONS, counts.tolist(), strict=True))
    down = data.features[data.condition == names.TRIAL_CONDITIONS.index("stairs_down")]
    for side in names.SIDES:
        h, l, v = (down[:, names.FEATURES.index(f"step_{k}_{side}")]
                   for k in ("height", "length", "velocity"))
        # Risers up to 20 cm (instructed stairs) and the landing FK's ~1.5 cm.
        assert h.max() < 0.03 and h.min() > -0.215 and np.mean(h < -0.1) > 0.4
        assert l.min() > 0.18 and v.min() > 0.0 and v.max() < 0.7  # 28 cm treads


def test_hemiparetic_walker_logs_the_requested_step_length_ratio(tmp_path):
    """The pipeline's own landings of a generated hemiparetic walker give Patterson's ratio
    (mean long / mean short step) that the subject was drawn with."""
    from jexo.data.synthetic.subjects import asymmetry_for_ratio

    subject = make_subject("P", 1.62, asymmetry=asymmetry_for_ratio(1.3), variability=0.01)
    spec = TrialSpec("level", "level", (Segment(30.0, LEVEL, 0.6),), speed_m_s=0.6)
    cols, meta, _ = generate_trial(subject, spec, "transparent", np.random.default_rng(3))
    strides = process_trial(read_trial(write_trial(tmp_path / "p.csv", cols, meta))).strides
    mean = {leg: np.mean([s.step_length_m for s in strides if s.leg == leg and s.start_s > 3])
            for leg in ("l", "r")}
    assert max(mean.values()) / min(mean.values()) == pytest.approx(1.3, abs=0.04)
    assert mean["l"] > mean["r"]  # a positive asymmetry lengthens the left step

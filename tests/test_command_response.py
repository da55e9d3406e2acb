"""Command response: the measurement against a scripted gait with a known answer, the
kinematic warp augmentation against plain float64 kinematics, and a small trained model's
response signs.

The scripted gait is independent of jexo: each ankle travels relative to the hip on a known
path (stance: straight back over half the stride; swing: forward with a lift), and the
joint angles come from a two-link inverse kinematics written out here, so the step length,
foot lift and ROM the reference should imply are known exactly.

The trained-model tests share one tiny controller (a module fixture: ~15 s of training and
compiling on a quiet 2-core CPU, most of this file's time).
"""

from __future__ import annotations

import numpy as np
import pytest

from jexo.evaluate.goals import GOALS
from jexo.evaluate.plots import COMMAND_RESPONSE_FILE
from jexo.evaluate.reference import controller_reference
from jexo.evaluate.response import QUANTITIES, reference_strides
from jexo.evaluate.subjects import segment_lengths_from_logs
from jexo.evaluate.sweep import (
    CHANGE_PAIRS,
    SWEEPS,
    change_key,
    command_for,
    command_response,
    enough_strides,
    measure,
    sweep_values,
)
from jexo.evaluate.walking import Walking, level_walking
from jexo.names import CHANNELS, FEATURES, TRIAL_CONDITIONS

DT = 0.05  # window spacing [s]
STRIDE_S = 2.0  # landings fall on window times: the implied features are exact there
HIP_HEIGHT = 0.62  # hip above the stance ankle [m]
DEFAULTS = {"step_length": 0.30, "step_clearance": 0.08}


def ankle_path(p, length, lift):
    """Ankle (x forward, z up) relative to the hip at stride fraction p of its own leg."""
    p = np.mod(p, 1.0)
    stance = p < 0.5
    s = np.clip((p - 0.5) / 0.5, 0.0, 1.0)
    x = np.where(stance, length / 2 - length * p / 0.5,
                 -length / 2 + length * (1 - np.cos(np.pi * s)) / 2)
    z = np.where(stance, -HIP_HEIGHT, -HIP_HEIGHT + lift * np.sin(np.pi * s) ** 2)
    return x, z


def plain_ik(x, z, a, b):
    """(hip, knee) of a two-link leg (trunk upright) reaching (x, z): plain float64 loop."""
    hip, knee = np.empty(len(x)), np.empty(len(x))
    for i in range(len(x)):
        d = np.hypot(x[i], z[i])
        knee[i] = np.pi - np.arccos((a * a + b * b - d * d) / (2 * a * b))
        hip[i] = np.arctan2(x[i], -z[i]) + np.arccos((a * a + d * d - b * b) / (2 * a * d))
    return hip, knee


def plain_fk(hip, knee, trunk, a, b):
    thigh = hip - trunk
    return (a * np.sin(thigh) + b * np.sin(thigh - knee),
            -a * np.cos(thigh) - b * np.cos(thigh - knee))


def scripted_angles(phase_l, length, lift, a, b):
    """Joint angles (n, 4) in JOINTS order for the left leg's stride fraction ``phase_l``."""
    cols = []
    for p in (phase_l, phase_l + 0.5):
        cols.append(plain_ik(*ankle_path(p, length, lift), a, b))
    return np.stack([cols[0][0], cols[1][0], cols[0][1], cols[1][1]], axis=1)


def scripted_walking(lengths=((0.40, 0.42), (0.37, 0.39)), seconds=12.0):
    """``seconds``: one duration for all subjects, or one per subject."""
    parts = []
    for s, duration in enumerate(np.broadcast_to(seconds, len(lengths))):
        time = np.arange(int(round(duration / DT))) * DT
        phase = np.mod(time / STRIDE_S * 100.0, 100.0)
        parts.append((time, np.stack([phase, np.mod(phase + 50.0, 100.0)], axis=1), s))
    t = np.concatenate([p[0] for p in parts])
    n = len(t)
    thigh = np.concatenate([np.full(len(p[0]), lengths[p[2]][0]) for p in parts])
    shank = np.concatenate([np.full(len(p[0]), lengths[p[2]][1]) for p in parts])
    return Walking(windows=np.zeros((n, 30, len(CHANNELS)), np.float32), time=t,
                      run=np.concatenate([np.full(len(p[0]), p[2]) for p in parts]),
                      subject=np.concatenate([np.full(len(p[0]), p[2]) for p in parts]),
                      true_phase=np.concatenate([p[1] for p in parts]),
                      kinematics=np.zeros((n, 8)), labels=np.zeros((n, 12)),
                      trunk=np.zeros(n), thigh=thigh, shank=shank,
                      subjects=tuple(f"S{i}" for i in range(len(lengths))),
                      segment_lengths="logs")


def scripted_controller(walking):
    """A reference that obeys the command exactly: IK of the commanded foot path."""
    v0 = DEFAULTS["step_length"] / STRIDE_S

    def reference(command):
        mask, values = np.asarray(command.mask), np.asarray(command.values, np.float64)
        wanted = dict(DEFAULTS)
        for kind in ("step_length", "step_clearance", "step_velocity"):
            i = FEATURES.index(f"{kind}_l")
            if mask[i]:
                wanted[kind] = values[i]
        speed = wanted.get("step_velocity", v0) / v0  # the same path, faster
        phase = np.mod(walking.true_phase + float(command.phase_advance), 100.0)
        theta, dtheta = np.zeros((len(walking), 4)), np.zeros((len(walking), 4))
        for s in np.unique(walking.subject):
            rows = walking.subject == s
            a, b = walking.thigh[rows][0], walking.shank[rows][0]
            p = phase[rows, 0] / 100.0
            theta[rows] = scripted_angles(p, wanted["step_length"], wanted["step_clearance"],
                                          a, b)
            eps = 1e-5
            ahead = scripted_angles(p + eps, wanted["step_length"], wanted["step_clearance"],
                                    a, b)
            behind = scripted_angles(p - eps, wanted["step_length"],
                                     wanted["step_clearance"], a, b)
            dtheta[rows] = (ahead - behind) / (2 * eps) / STRIDE_S * speed
        return theta, dtheta, phase

    return reference


@pytest.fixture(scope="module")
def scripted_result():
    walking = scripted_walking()
    return walking, measure(scripted_controller(walking), walking)


def test_implied_step_length_and_lift_follow_a_scripted_command(scripted_result):
    _, result = scripted_result
    sl = result["step_length"]
    np.testing.assert_allclose(sl["implied_step_length_m"], sl["values"], atol=1e-6)
    assert sl["tracking_slope"] == pytest.approx(1.0, abs=1e-4)
    assert sl["tracking_max_error"] < 1e-5
    assert sl["monotonic"] == {"hip_rom_deg": True, "implied_step_length_m": True}
    assert sl["implied_step_length_change_m"] == pytest.approx(0.34 - 0.18, abs=1e-6)
    cl = result["step_clearance"]
    np.testing.assert_allclose(cl["implied_foot_lift_m"], cl["values"], atol=1e-6)
    np.testing.assert_allclose(cl["implied_step_length_m"], DEFAULTS["step_length"], atol=1e-6)
    assert cl["implied_foot_lift_change_m"] == pytest.approx(0.10, abs=1e-6)
    assert result["goals"]["step_length_tracking_slope"]["met"]
    assert result["self_selected"]["implied_step_length_m"] == pytest.approx(0.30, abs=1e-6)


def test_rom_matches_a_dense_independent_evaluation(scripted_result):
    walking, result = scripted_result
    dense = np.linspace(0.0, 1.0, 4001)
    for i, length in enumerate(result["step_length"]["values"]):
        roms = {"hip": [], "knee": []}
        for s in range(len(walking.subjects)):
            a, b = walking.thigh[walking.subject == s][0], walking.shank[walking.subject == s][0]
            angles = np.degrees(scripted_angles(dense, length, DEFAULTS["step_clearance"], a, b))
            roms["hip"].append(np.ptp(angles[:, 0]))
            roms["knee"].append(np.ptp(angles[:, 2]))
        # windows 50 ms apart sample the cycle at 2.5 %: the peaks are hit to a few 0.01 deg
        assert result["step_length"]["hip_rom_deg"][i] == pytest.approx(np.mean(roms["hip"]),
                                                                        abs=0.1)
        assert result["step_length"]["knee_rom_deg"][i] == pytest.approx(np.mean(roms["knee"]),
                                                                         abs=0.3)
    sl = result["step_length"]
    assert sl["hip_rom_change_deg"] == pytest.approx(
        sl["hip_rom_deg"][sl["values"].index(0.34)] - sl["hip_rom_deg"][sl["values"].index(0.18)])


def test_velocity_and_phase_advance_responses(scripted_result):
    _, result = scripted_result
    v0 = DEFAULTS["step_length"] / STRIDE_S
    base = result["self_selected"]
    sv = result["step_velocity"]
    for joint in ("hip", "knee"):
        expected = base[f"{joint}_rms_velocity_rad_s"] * (0.32 - 0.12) / v0
        assert sv[f"{joint}_rms_velocity_change_rad_s"] == pytest.approx(expected, rel=1e-6)
    assert sv["monotonic"] == {"hip_rms_velocity_rad_s": True, "knee_rms_velocity_rad_s": True}
    pa = result["phase_advance"]
    # The hip reference over the true cycle is the self-selected one shifted by the advance.
    np.testing.assert_allclose(pa["hip_lead_pct"], pa["values"], atol=1.0)
    assert pa["tracking_slope"] == pytest.approx(1.0, abs=0.05)
    assert pa["monotonic"] == {"hip_lead_pct": True}


def test_reference_strides_ignore_jitter_at_the_wrap():
    t = np.arange(0, 6.0, DT)
    phase = np.mod(t / 2.0 * 100.0, 100.0)
    noisy = phase.copy()
    noisy[np.flatnonzero(np.isclose(t, 2.05))] = 99.0  # one window falls back over the wrap
    for p in (phase, noisy):
        np.testing.assert_allclose(reference_strides(t, p), [2.0, 4.0], atol=1e-9)


def test_sweeps_cover_the_command_ranges():
    from jexo.names import COMMAND_RANGES, PHASE_ADVANCE_RANGE

    for kind in SWEEPS:
        values = sweep_values(kind)
        low, high = PHASE_ADVANCE_RANGE if kind == "phase_advance" else COMMAND_RANGES[kind]
        assert values[0] == low and values[-1] == high and values == sorted(values)
        assert all(v in values for v in CHANGE_PAIRS[kind])


def _toy_dataset():
    """Three trials: slow level walking with a gap, fast level walking, stairs."""
    from jexo.data.dataset import Dataset

    rows = []
    for trial, (condition, speed, times) in enumerate((
            ("level", 0.3, np.r_[np.arange(0, 5, DT), np.arange(8, 12, DT)]),
            ("level", 1.2, np.arange(0, 5, DT)), ("stairs_up", 0.4, np.arange(0, 5, DT)))):
        for t in times:
            rows.append((trial, condition, speed, t))
    n = len(rows)
    features = np.zeros((n, 12), np.float32)
    for i, (_, _, speed, t) in enumerate(rows):
        for s in "lr":
            features[i, FEATURES.index(f"step_velocity_{s}")] = speed / 2
            angle = 2 * np.pi * ((t / 1.5) % 1.0 + (0.5 if s == "r" else 0.0))
            features[i, FEATURES.index(f"phase_cos_{s}")] = np.cos(angle)
            features[i, FEATURES.index(f"phase_sin_{s}")] = np.sin(angle)
    return Dataset(windows=np.zeros((n, 30, 15), np.float32), features=features,
                   kinematics=np.zeros((n, 8), np.float32),
                   time=np.array([r[3] for r in rows]), subject=np.zeros(n, np.int32),
                   condition=np.array([TRIAL_CONDITIONS.index(r[1]) for r in rows], np.int32),
                   controller=np.zeros(n, np.int32), trial=np.array([r[0] for r in rows],
                                                                    np.int32),
                   subjects=("S01",), trials=("a", "b", "c"))


def test_a_subject_without_whole_strides_is_left_out_not_measured_as_nan():
    # 12 s at a 2 s stride: 5 whole strides a leg; 3 s: one (right landings at 1 and 3 s).
    walking = scripted_walking(seconds=(12.0, 3.05))
    kept, left_out = enough_strides(walking)
    assert kept.subjects == ("S0",) and len(kept) == 240 and set(left_out) == {"S1"}
    assert left_out["S1"].startswith("1 whole strides in 3.0 s")
    result = measure(scripted_controller(kept), kept, sweeps=("step_length",))
    assert np.all(np.isfinite(result["step_length"]["hip_rom_deg"]))
    with pytest.raises(ValueError, match="too little level walking.*S0.*S1"):
        enough_strides(scripted_walking(seconds=3.0))


def test_level_walking_keeps_slow_level_runs():
    data = _toy_dataset()
    walking = level_walking(data, {"S01": (0.41, 0.43)}, max_windows_per_subject=None)
    assert len(walking) == 100 + 80  # the slow level trial only, both stretches
    assert walking.run.max() == 1 and walking.segment_lengths == "logs"
    assert np.all(walking.thigh == 0.41) and np.all(np.diff(walking.time[walking.run == 0]) > 0)
    capped = level_walking(data, None, max_windows_per_subject=120, min_run_windows=10)
    assert len(capped) == 120 and capped.segment_lengths == "x2_default"
    assert set(np.bincount(capped.run)) == {60}  # an equal share of each run
    with pytest.raises(ValueError, match="no level walking"):
        level_walking(data, max_speed_m_s=0.1)


def test_controller_reference_is_the_controller_step():
    import jax
    from propagate_fixtures import SMALL_CPM, SMALL_FEM, random_params

    from jexo.models.artefact import ArtefactMeta
    from jexo.propagate.step import StepConfig, step

    params = random_params(3)
    meta = ArtefactMeta(fem=SMALL_FEM, cpm=SMALL_CPM, members=2)
    walking = scripted_walking(lengths=((0.4, 0.42),), seconds=0.35)
    windows = np.random.default_rng(0).normal(size=walking.windows.shape).astype(np.float32)
    walking = Walking(**{**walking.__dict__, "windows": windows})
    reference = controller_reference(params, meta, walking, n_samples=16, seed=4, chunk=4)
    command = command_for("step_length", 0.3)._replace(
        phase_advance=np.float32(5.0))
    theta, dtheta, phase = reference(command)
    cfg = StepConfig(n_samples=16, fem=SMALL_FEM, cpm=SMALL_CPM)
    for i, window in enumerate(windows):
        ref = step(params, window, command, jax.random.key(4), config=cfg)
        np.testing.assert_allclose(theta[i], ref.theta_d, atol=1e-5)
        np.testing.assert_allclose(dtheta[i], ref.dtheta_d, atol=1e-5)
        cos, sin = ref.mu_f[FEATURES.index("phase_cos_l")], ref.mu_f[FEATURES.index("phase_sin_l")]
        expected = np.mod(np.degrees(np.arctan2(sin, cos)) / 3.6, 100.0)
        assert abs((phase[i, 0] - expected + 50) % 100 - 50) < 1e-3


# --- the kinematic warp augmentation --------------------------------------------------------


def _gait_samples(n_cycles=3, per_cycle=200, length=0.3, lift=0.08, a=0.39, b=0.40):
    p = np.arange(n_cycles * per_cycle) / per_cycle
    angles = scripted_angles(p, length, lift, a, b)
    return p, angles


def test_warp_angles_scale_the_ankle_separation_and_lift():
    from jexo.train.augment import warp_angles

    _, angles = _gait_samples()
    n = len(angles)
    trunk = np.full(n, 0.05)
    angles = angles + np.array([0.05, 0.05, 0.0, 0.0])  # the same leg poses, trunk leaning
    a, b = np.full(n, 0.39), np.full(n, 0.40)
    same = warp_angles(angles, trunk, np.ones(n), np.ones(n), a, b)
    np.testing.assert_allclose(same, angles, atol=1e-12)
    warped = warp_angles(angles, trunk, np.full(n, 1.5), np.full(n, 2.0), a, b)
    xl, zl = plain_fk(angles[:, 0], angles[:, 2], trunk, 0.39, 0.40)
    xr, zr = plain_fk(angles[:, 1], angles[:, 3], trunk, 0.39, 0.40)
    wxl, wzl = plain_fk(warped[:, 0], warped[:, 2], trunk, 0.39, 0.40)
    wxr, wzr = plain_fk(warped[:, 1], warped[:, 3], trunk, 0.39, 0.40)
    np.testing.assert_allclose(wxl - wxr, 1.5 * (xl - xr), atol=1e-9)
    np.testing.assert_allclose(wzl - wzr, 2.0 * (zl - zr), atol=1e-9)
    # The lower (supporting) ankle keeps its distance to the hip in single support.
    single = np.abs(zl - zr) > 0.04
    low = np.where(zl < zr, np.hypot(xl, zl), np.hypot(xr, zr))
    wlow = np.where(zl < zr, np.hypot(wxl, wzl), np.hypot(wxr, wzr))
    np.testing.assert_allclose(wlow[single], low[single], atol=2e-3)


def test_warp_pairs_features_and_velocities():
    from jexo.train.augment import AugmentConfig, warp_angles, warp_pairs

    p, angles = _gait_samples(per_cycle=400)
    stride = 1.6
    t = p * stride
    velocity = np.gradient(angles, t, axis=0)
    n = len(t)
    trunk = np.full(n, 0.02)
    features = np.zeros((n, 12))
    for s in "lr":
        features[:, FEATURES.index(f"step_length_{s}")] = 0.3
        features[:, FEATURES.index(f"step_clearance_{s}")] = 0.08
        features[:, FEATURES.index(f"step_height_{s}")] = 0.01
        features[:, FEATURES.index(f"step_velocity_{s}")] = 0.3 / stride
    kinematics = np.concatenate([angles, velocity], axis=1)
    condition = np.where(np.arange(n) % 2 == 0, TRIAL_CONDITIONS.index("level"),
                         TRIAL_CONDITIONS.index("stairs_up"))
    cfg = AugmentConfig(warp_ratio=0.5, warp_share=1.0, length_scale=(1.5, 1.5),
                        lift_scale=(2.0, 2.0), rate_scale=(1.2, 1.2), stride_time_s=(0.1, 99.0))
    import jax

    out = warp_pairs(features, kinematics, np.repeat(trunk[:, None], 30, axis=1), condition,
                     cfg, jax.random.key(0))
    assert len(out.source) == n // 2 and np.all(condition[out.source] == 0)  # level only
    f = out.features
    np.testing.assert_allclose(f[:, FEATURES.index("step_length_l")], 0.45, rtol=1e-6)
    np.testing.assert_allclose(f[:, FEATURES.index("step_clearance_r")], 0.16, rtol=1e-6)
    np.testing.assert_allclose(f[:, FEATURES.index("step_height_l")], 0.02, rtol=1e-6)
    np.testing.assert_allclose(f[:, FEATURES.index("step_velocity_r")], 0.3 / stride * 1.8,
                               rtol=1e-6)
    # Angles: the warp; velocities: the time derivative of the warped motion, 1.2 x faster.
    warped = warp_angles(angles, trunk, np.full(n, 1.5), np.full(n, 2.0), np.full(n, 0.39),
                         np.full(n, 0.40))
    np.testing.assert_allclose(out.kinematics[:, :4], warped[out.source], atol=1e-9)
    expected = 1.2 * np.gradient(warped, t, axis=0)
    inner = (out.source > 2) & (out.source < n - 3)
    np.testing.assert_allclose(out.kinematics[inner, 4:], expected[out.source[inner]],
                               atol=0.02 * np.abs(expected).max())


# --- a small trained model -----------------------------------------------------------------


def scripted_dataset(subjects, seed):
    """Level walking of the scripted gait with step length, lift and cadence varied apart."""
    from jexo.data.dataset import Dataset

    rng = np.random.default_rng(seed)
    parts = {k: [] for k in ("windows", "features", "kinematics", "time", "subject",
                             "condition", "controller", "trial")}
    trials = []
    for s in range(subjects):
        a, b = rng.uniform(0.37, 0.42), rng.uniform(0.38, 0.43)
        for length, lift, stride in ((0.2, 0.05, 1.6), (0.45, 0.06, 2.4), (0.3, 0.15, 2.0),
                                     (0.25, 0.1, 1.2), (0.4, 0.12, 1.4), (0.35, 0.07, 3.0)):
            t = np.arange(0.0, 3 * stride, 0.01)
            p = t / stride + rng.uniform()
            angles = scripted_angles(p, length, lift, a, b)
            velocity = np.gradient(angles, t, axis=0)
            dx = plain_fk(angles[:, 0], angles[:, 2], 0.0, a, b)
            dr = plain_fk(angles[:, 1], angles[:, 3], 0.0, a, b)
            channels = np.zeros((len(t), 15))
            channels[:, :4], channels[:, 4:8] = angles, velocity
            channels[:, 13], channels[:, 14] = dx[0] - dr[0], dx[1] - dr[1]
            features = np.zeros((len(t), 12))
            for leg, side in enumerate("lr"):
                angle = 2 * np.pi * np.mod(p + 0.5 * leg, 1.0)
                features[:, FEATURES.index(f"phase_cos_{side}")] = np.cos(angle)
                features[:, FEATURES.index(f"phase_sin_{side}")] = np.sin(angle)
                features[:, FEATURES.index(f"step_length_{side}")] = length
                features[:, FEATURES.index(f"step_clearance_{side}")] = lift
                features[:, FEATURES.index(f"step_velocity_{side}")] = length / stride
            ends = np.arange(29, len(t), 5)
            parts["windows"].append(np.stack([channels[e - 29:e + 1] for e in ends]))
            parts["features"].append(features[ends])
            parts["kinematics"].append(np.concatenate([angles, velocity], axis=1)[ends])
            parts["time"].append(t[ends])
            for k, v in (("subject", s), ("condition", 0), ("controller", 0),
                         ("trial", len(trials))):
                parts[k].append(np.full(len(ends), v))
            trials.append(f"S{s}_{len(trials)}")
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    for k in ("windows", "features", "kinematics"):
        arrays[k] = arrays[k].astype(np.float32)
    for k in ("subject", "condition", "controller", "trial"):
        arrays[k] = arrays[k].astype(np.int32)
    return Dataset(**arrays, subjects=tuple(f"S{s:02d}" for s in range(subjects)),
                   trials=tuple(trials))


@pytest.fixture(scope="module")
def small_model():
    """A tiny controller trained in seconds on the scripted gait (FEM barely trained)."""
    from jexo.train.config import OptimConfig, preset
    from jexo.train.fit import train_controller

    config = preset("tiny", members=2, sigma_max_samples=8,
                    fem_optim=OptimConfig(batch_size=64, max_epochs=1, max_steps_per_epoch=1),
                    cpm_optim=OptimConfig(learning_rate=1e-2, batch_size=128, max_epochs=15,
                                          patience=15, max_steps_per_epoch=25,
                                          final_lr_fraction=0.1))
    params, meta, _ = train_controller(scripted_dataset(4, seed=0), config, progress=False)
    return params, meta


def test_small_trained_cpm_answers_each_command_with_the_right_sign(small_model):
    result = command_response(small_model, scripted_dataset(2, seed=1), source="cpm",
                              sweeps=("step_length", "step_clearance", "step_velocity"),
                              max_windows_per_subject=300)
    sl, cl, sv = result["step_length"], result["step_clearance"], result["step_velocity"]
    assert sl["hip_rom_change_deg"] > 0 and sl["implied_step_length_change_m"] > 0.05
    assert cl["knee_rom_change_deg"] > 0 and cl["implied_foot_lift_change_m"] > 0.005
    assert sv["hip_rms_velocity_change_rad_s"] > 0 and sv["knee_rms_velocity_change_rad_s"] > 0


def test_evaluate_reports_the_command_response(small_model, tmp_path):
    from jexo.demo.report import command_response_section
    from jexo.evaluate import evaluate

    held_out = scripted_dataset(2, seed=1)
    result = evaluate(small_model, held_out, n_samples=8, max_windows=100, plots=tmp_path,
                      command_response=True, command_samples=8, command_windows=100)
    response = result["command_response"]
    assert {"fem_mae", "cpm_r2", "calibration"} <= set(result)  # the existing keys stay
    assert set(SWEEPS) | {"self_selected", "logged", "goals", "settings"} <= set(response)
    for kind in SWEEPS:
        sweep = response[kind]
        assert len(sweep["values"]) == len(sweep["hip_rom_deg"]) == len(sweep["strides"])
        assert {change_key(q) for q in QUANTITIES} <= set(sweep)
    assert set(response["goals"]) == set(GOALS)
    assert response["settings"]["segment_lengths"] == "x2_default"
    # The measurement on the logged angles finds the subjects' own step lengths.
    logged = response["logged"]
    assert logged["implied_step_length_m"] == pytest.approx(logged["labels_step_length_m"],
                                                            abs=0.01)
    assert (tmp_path / COMMAND_RESPONSE_FILE).stat().st_size > 10_000
    section = "\n".join(command_response_section(response))
    assert "step length 0.18 → 0.34 m" in section and "goals met" in section


def test_segment_lengths_come_from_the_sidecars(tmp_path):
    import json

    (tmp_path / "S01").mkdir()
    (tmp_path / "S01" / "a.json").write_text(json.dumps(
        {"subject_id": "S01", "thigh_length_m": 0.41, "shank_length_m": 0.43}))
    (tmp_path / "b.json").write_text(json.dumps({"subject_id": "S02"}))  # X2 defaults
    (tmp_path / "c.json").write_text("not json")
    from jexo.x2_constants import SHANK_LENGTH_M, THIGH_LENGTH_M

    assert segment_lengths_from_logs(tmp_path) == {
        "S01": (0.41, 0.43), "S02": (THIGH_LENGTH_M, SHANK_LENGTH_M)}

"""The tracking metric recovers known stride features from scripted motions (no physics).

The reference is the generator's own ``intended_gait``: its ``strides`` are the paper's
features computed on its 1 kHz motion at the planned heel strikes; the metric sees only
100 Hz angles, trunk pitch and foot-plate loads, as it does on a simulated trace.
"""

from __future__ import annotations

import numpy as np
import pytest

from jexo.data.synthetic.intent import intended_gait
from jexo.data.synthetic.subjects import sample_subjects
from jexo.data.synthetic.terrain import Segment, stairs
from jexo.names import JOINTS
from jexo.sim import tracking
from jexo.sim.plan import make_plan

SUBJECT = sample_subjects(1, 3)[0]


def _gait(segments):
    gait = intended_gait(SUBJECT, segments, rate_hz=100.0, seed=2)
    q = np.stack([gait[j] for j in JOINTS], axis=1)
    loads = np.stack([gait["contact_l"], gait["contact_r"]], axis=1) * 600.0 + 5.0
    return gait, q, loads


def _by_start(strides):
    return {(s["leg"], round(s["start_s"], 1)): s for s in strides}


@pytest.mark.parametrize("overrides", [{}, {"step_length_m": 0.32, "clearance_m": 0.13}])
def test_features_at_known_strikes_match_the_scripted_motion(overrides):
    gait, q, _ = _gait([Segment(14.0, speed_m_s=0.4, **overrides)])
    strides, _ = tracking.strides_from_events(gait["time"], q, gait["trunk"],
                                              gait["heel_strikes"], SUBJECT.thigh_length_m,
                                              SUBJECT.shank_length_m)
    truth = _by_start(gait["strides"])
    assert len(strides) == len(gait["strides"]) > 0
    for s in strides:
        want = truth[(s.leg, round(s.start_s, 1))]
        # 100 Hz samples against the generator's 1 kHz motion.
        assert s.step_length_m == pytest.approx(want["step_length_m"], abs=0.002)
        assert s.step_clearance_m == pytest.approx(want["step_clearance_m"], abs=0.002)
        assert s.step_height_m == pytest.approx(want["step_height_m"], abs=0.002)
        assert s.step_velocity_m_s == pytest.approx(want["step_velocity_m_s"], abs=0.002)


def test_strikes_from_foot_loads_and_the_features_they_give():
    gait, q, loads = _gait([Segment(14.0, speed_m_s=0.4)])
    walked, _ = tracking.realized_strides(gait["time"], q, gait["trunk"], loads,
                                          SUBJECT.thigh_length_m, SUBJECT.shank_length_m)
    truth = _by_start(gait["strides"])
    matched = 0
    for s in walked:
        want = truth.get((s.leg, round(s.start_s, 1)))
        if want is None:
            continue
        matched += 1
        # A 100 Hz load steps at the contact sample: strikes within one sample (10 ms),
        # which moves the landing by the ankles' relative speed at landing times 10 ms.
        assert s.start_s == pytest.approx(want["start_s"], abs=0.011)
        assert s.step_length_m == pytest.approx(want["step_length_m"], abs=0.02)
        assert s.step_clearance_m == pytest.approx(want["step_clearance_m"], abs=0.003)
    assert matched >= 0.8 * len(gait["strides"]) > 0


def test_stair_landings_recover_the_riser():
    rise = 0.16
    gait, q, loads = _gait([Segment(2.0, speed_m_s=0.25),
                            Segment(4.5, terrain=stairs(rise), speed_m_s=0.25),
                            Segment(3.0, speed_m_s=0.25)])
    _, landed = tracking.realized_strides(gait["time"], q, gait["trunk"], loads,
                                          SUBJECT.thigh_length_m, SUBJECT.shank_length_m)
    plan = make_plan(q, np.stack([gait["phase_l"], gait["phase_r"]], 1), gait["pelvis_x"],
                     gait["pelvis_z"], gait["trunk"])
    _, intended = tracking.intended_strides(plan, SUBJECT.thigh_length_m,
                                            SUBJECT.shank_length_m)
    on_stairs = [s for s in intended if abs(s.step_height_m) > 0.5 * rise]
    assert len(on_stairs) >= 3
    for s in on_stairs:  # the plan's landings are one riser each
        assert s.step_height_m == pytest.approx(rise, abs=0.02)
    errors = tracking.step_height_errors(landed, intended, 0.5 * rise)
    assert len(errors) == len(on_stairs)
    assert np.max(np.abs(errors)) < 0.005


def test_summary_reports_error_and_the_share_moved():
    gait, q, loads = _gait([Segment(14.0, speed_m_s=0.4)])
    plan = make_plan(q, np.stack([gait["phase_l"], gait["phase_r"]], 1), gait["pelvis_x"],
                     gait["pelvis_z"], gait["trunk"])
    thigh, shank = SUBJECT.thigh_length_m, SUBJECT.shank_length_m
    own, _ = tracking.intended_strides(plan, thigh, shank)
    # The wearer walked their own gait: zero share moved, error = own - commanded.
    walked, _ = tracking.strides_from_events(gait["time"], q, gait["trunk"],
                                             gait["heel_strikes"], thigh, shank)
    want = tracking.feature_medians(tracking.settled(own, 0.0, 14.0, 0))["step_length"]
    summary = tracking.tracking_summary(walked, own, {"step_length": want + 0.1}, 0.0, 14.0)
    assert summary["moved_step_length"] == pytest.approx(0.0, abs=0.05)
    assert summary["error_step_length"] == pytest.approx(-0.1, abs=0.005)
    assert np.isnan(summary["commanded_step_clearance"])
    assert np.isnan(summary["moved_step_clearance"])
    assert summary["strides_measured"] == len(
        tracking.settled(walked, 0.0, 14.0, tracking.SETTLE_STRIDES))


def test_phase_strikes_find_the_wraps():
    time = np.arange(0, 5, 0.01)
    phase = np.stack([(time * 50.0) % 100, (time * 50.0 + 50) % 100], 1)  # 2 s strides
    strikes = tracking.phase_strikes(time, phase)
    np.testing.assert_allclose(strikes["l"], [2.0, 4.0], atol=1e-6)
    np.testing.assert_allclose(strikes["r"], [1.0, 3.0], atol=1e-6)

"""Forward kinematics, stride features and FEM channels against independent references."""

import numpy as np
import pytest
from _logs import jittery_time, strike_times, walk_columns

from jexo import names
from jexo.data.channels import compute_channels, derive_velocities
from jexo.data.events import stride_intervals
from jexo.data.features import leg_labels, leg_strides
from jexo.data.kinematics import ankle_position, relative_foot_position

L1, L2 = 0.39, 0.40
HALF_PI = np.pi / 2


@pytest.mark.parametrize("hip, knee, trunk, expected", [
    (0.0, 0.0, 0.0, (0.0, -(L1 + L2))),  # standing straight
    (HALF_PI, HALF_PI, 0.0, (L1, -L2)),  # thigh horizontal forward, shank vertical
    (0.0, HALF_PI, 0.0, (-L2, -L1)),  # thigh vertical, shank horizontal backward
    (0.3, 0.0, 0.3, (0.0, -(L1 + L2))),  # leaning forward with the hip flexed as much
    (0.0, 0.0, 0.2, (-(L1 + L2) * np.sin(0.2), -(L1 + L2) * np.cos(0.2))),  # lean: feet back
    (HALF_PI, 0.0, HALF_PI, (0.0, -(L1 + L2))),
])
def test_ankle_position_of_hand_computed_poses(hip, knee, trunk, expected):
    np.testing.assert_allclose(ankle_position(hip, knee, trunk, L1, L2), expected, atol=1e-12)


def _reference_relative_path(cols_at, t, leg, thigh, shank):
    """Swing foot minus stance foot at times t by rotation matrices (independent of jexo)."""
    def ankle(side):
        c = cols_at(t)
        out = []
        for hip, knee, trunk in zip(c[f"hip_{side}"], c[f"knee_{side}"], c["trunk"],
                                    strict=True):
            def rot(a):  # rotation in the x-z plane that turns "down" forward by a
                return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
            down = np.array([0.0, -1.0])
            thigh_dir = rot(hip - trunk) @ down
            shank_dir = rot(hip - trunk) @ rot(-knee) @ down
            out.append(thigh * thigh_dir + shank * shank_dir)
        return np.array(out)
    other = "r" if leg == "l" else "l"
    d = ankle(leg) - ankle(other)
    return d[:, 0], d[:, 1]


WALK = dict(stride_s=1.2, first_strike_s=0.25, amplitude=0.32)


def _strides(leg, **walk):
    time = jittery_time(4.0, seed=7)
    cols = walk_columns(time, **walk)
    dx, dz = relative_foot_position(cols["hip_l"], cols["knee_l"], cols["hip_r"],
                                    cols["knee_r"], cols["trunk"], L1, L2)
    intervals = stride_intervals(strike_times(4.0, walk["stride_s"], walk["first_strike_s"],
                                              leg))
    return time, intervals, leg_strides(leg, time, dx, dz, intervals)


@pytest.mark.parametrize("leg", ["l", "r"])
def test_straight_legs_in_antiphase_give_closed_form_features(leg):
    # Hips at +-A at each strike, knees straight: l = 2 (L1 + L2) sin A, h = c = 0.
    _, intervals, strides = _strides(leg, **WALK)
    strikes = strike_times(4.0, WALK["stride_s"], WALK["first_strike_s"], leg)
    assert len(strides) == len(strikes) - 1 >= 2
    step = 2 * (L1 + L2) * np.sin(WALK["amplitude"])
    for s in strides:
        assert s.step_length_m == pytest.approx(step, abs=2e-4)
        assert s.step_height_m == pytest.approx(0.0, abs=1e-9)
        assert s.step_clearance_m == pytest.approx(0.0, abs=1e-9)
        assert s.step_velocity_m_s == pytest.approx(step / WALK["stride_s"], abs=2e-4)
        assert s.duration_s == pytest.approx(WALK["stride_s"])


@pytest.mark.parametrize("leg", ["l", "r"])
def test_features_match_an_independent_reference_with_knees_and_trunk(leg):
    walk = dict(WALK, knee_swing=1.0, knee_offset_r=0.15, trunk=0.12)
    _, _, strides = _strides(leg, **walk)

    def cols_at(t):
        return walk_columns(np.atleast_1d(t), **walk)
    for s in strides:
        t_k = np.linspace(s.start_s, s.end_s, 101)
        x, z = _reference_relative_path(cols_at, t_k, leg, L1, L2)
        np.testing.assert_allclose(s.path_x_m, x, atol=2e-3)
        np.testing.assert_allclose(s.path_z_m, z, atol=2e-3)
        assert s.step_height_m == pytest.approx(z[-1], abs=1e-3)
        assert s.step_length_m == pytest.approx(x[-1], abs=1e-3)
        assert s.step_clearance_m == pytest.approx(z.max(), abs=1e-3)
        assert s.step_clearance_m > 0.05  # the knee bump lifts the swing foot
        assert s.step_velocity_m_s == pytest.approx(x[-1] / (s.end_s - s.start_s), abs=1e-3)


def test_each_sample_carries_the_features_of_its_stride():
    time, intervals, strides = _strides("l", **dict(WALK, knee_swing=0.8))
    grid = np.arange(0.0, 4.0, 0.01)
    labels = leg_labels(grid, intervals, strides)
    assert labels.shape == (len(grid), 6)
    for (start, end), s in zip(intervals, strides, strict=True):
        inside = (grid >= start) & (grid < end)
        np.testing.assert_allclose(labels[inside, 2:], np.tile(s.features(), (inside.sum(), 1)))
        phase = 100 * (grid[inside] - start) / (end - start)
        np.testing.assert_allclose(labels[inside, 0], np.cos(2 * np.pi * phase / 100), atol=1e-9)
    outside = (grid < intervals[0, 0]) | (grid >= intervals[-1, 1])
    assert np.all(np.isnan(labels[outside]))


def _sample_columns(n=5, seed=0):
    rng = np.random.default_rng(seed)
    cols = {name: rng.uniform(-1, 1, n) for name in names.LOG_REQUIRED_COLUMNS}
    cols |= {name: rng.uniform(-3, 3, n) for name in names.JOINT_VELOCITIES}
    cols["fsr_l"], cols["fsr_r"] = rng.uniform(0, 500, n), rng.uniform(0, 500, n)
    return cols


def test_channels_in_names_order_with_foot_position():
    cols = _sample_columns()
    out = compute_channels(cols, L1, L2)
    assert out.shape == (5, len(names.CHANNELS))
    for j, name in enumerate(names.CHANNELS[:-2]):
        np.testing.assert_array_equal(out[:, j], cols[name])
    xl = L1 * np.sin(cols["hip_l"] - cols["trunk"]) + L2 * np.sin(
        cols["hip_l"] - cols["trunk"] - cols["knee_l"])
    xr = L1 * np.sin(cols["hip_r"] - cols["trunk"]) + L2 * np.sin(
        cols["hip_r"] - cols["trunk"] - cols["knee_r"])
    np.testing.assert_allclose(out[:, names.CHANNELS.index("foot_dx")], xl - xr, atol=1e-12)
    share = compute_channels(cols, L1, L2, channels=("load_share_l",))[:, 0]
    np.testing.assert_allclose(share, cols["fsr_l"] / (cols["fsr_l"] + cols["fsr_r"]))


def test_channels_work_on_single_jax_samples_under_jit():
    import jax
    import jax.numpy as jnp

    cols = _sample_columns(n=3, seed=1)
    expected = compute_channels(cols, L1, L2, channels=names.CHANNELS + ("load_share_l",))
    fn = jax.jit(lambda c: compute_channels(c, L1, L2,
                                            channels=names.CHANNELS + ("load_share_l",)))
    for i in range(3):
        sample = {k: jnp.asarray(v[i], dtype=jnp.float32) for k, v in cols.items()}
        np.testing.assert_allclose(np.asarray(fn(sample)), expected[i], rtol=1e-5, atol=1e-5)


def test_missing_velocities_are_derived():
    time = jittery_time(2.0, seed=9)
    cols = {j: np.sin(3.0 * time + k) for k, j in enumerate(names.JOINTS)}
    derived = derive_velocities(time, cols)
    assert set(derived) == set(names.JOINT_VELOCITIES)
    for k, j in enumerate(names.JOINTS):
        inner = slice(1, -1)  # the end points use one-sided differences
        np.testing.assert_allclose(derived["d" + j][inner], 3.0 * np.cos(3.0 * time + k)[inner],
                                   atol=2e-3)
    without = {k: v for k, v in _sample_columns().items() if k not in names.JOINT_VELOCITIES}
    with pytest.raises(KeyError, match="derive_velocities"):
        compute_channels(without, L1, L2)

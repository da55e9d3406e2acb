"""The X2 + wearer model: anthropometry written into the MJCF, and MJX against MuJoCo's C engine."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from jexo.sim import model_path
from jexo.sim.anthropometry import Body, segment_inertials
from jexo.sim.x2_model import apply_body, body_leaves, layout, load_mj_model, put_model

SECONDS = 1.0
# MJX runs in float32, the C engine in float64; over 1000 steps with foot contacts, joint
# friction and damping the joint angles and the root stay within this (observed 1e-6 rad on
# a 2-core Xeon; float32 round-off grows with contact events, hence the margin).
JOINT_TOLERANCE_RAD = 1e-4


def test_plain_mujoco_loads_the_model():
    m = mujoco.MjModel.from_xml_path(str(model_path()))
    assert (m.nq, m.nv, m.nu) == (9, 9, 13)
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "fsr_l") >= 0


def test_xml_inertials_are_the_anthropometric_ones():
    m, lay = load_mj_model(), layout()
    leaves = body_leaves(Body())
    ids = np.array(list(lay.body.values()))
    np.testing.assert_allclose(m.body_mass[ids], leaves["mass"], rtol=1e-4)
    np.testing.assert_allclose(m.body_ipos[ids], leaves["ipos"], atol=1e-4)
    np.testing.assert_allclose(m.body_inertia[ids], leaves["inertia"], rtol=1e-3)
    # Winter's fractions: the wearer's segments sum to 70 kg * (0.678 + 2 (0.1 + 0.0465 +
    # 0.0145)) = 70 kg; plus the X2's 20.7 kg of links and backpack.
    total = sum(v[0] * (1 if k == "pelvis" else 2) for k, v in segment_inertials(Body()).items())
    assert total == pytest.approx(70.0 + 2 * (2.84 + 1.11 + 1.25) + 10.3, rel=1e-6)


def test_apply_body_rescales_only_what_it_should():
    model = put_model()
    tall = Body.from_height(1.90, 85.0)
    scaled = apply_body(model, body_leaves(tall))
    lay = layout()
    shank = lay.body["shank_l"]
    assert float(scaled.body_pos[shank, 2]) == pytest.approx(-0.39 * 1.90 / 1.74, rel=1e-5)
    assert float(jnp.sum(scaled.body_mass)) == pytest.approx(85.0 + 20.7, rel=1e-5)
    same = apply_body(model, body_leaves(Body()))
    for field in ("body_mass", "body_pos", "body_ipos", "geom_pos", "site_pos"):
        np.testing.assert_allclose(getattr(same, field), getattr(model, field), atol=1e-4)


def _standing_pose(m, lay):
    qpos = m.qpos0.copy()
    qpos[lay.joint_qpos] = (0.2, -0.1, 0.15, 0.05)  # hip_l, hip_r, knee_l, knee_r
    qpos[lay.root_qpos[1]] = -0.012  # feet just touching the floor
    return qpos


def _torques(m, lay, steps):
    """Smooth joint torques plus 80 % weight support on the root: contacts stay active."""
    t = np.arange(steps) * m.opt.timestep
    ctrl = np.zeros((steps, m.nu))
    amp = np.array([15.0, -12.0, 8.0, -6.0])
    ctrl[:, lay.human_act] = amp * np.sin(2 * np.pi * np.array([1.0, 1.3, 1.7, 0.9]) * t[:, None])
    ctrl[:, lay.harness_act[1]] = 0.8 * m.body_mass.sum() * 9.81
    ctrl[:, lay.harness_act[2]] = 20.0 * np.sin(2 * np.pi * 0.5 * t)
    return ctrl


def test_mjx_agrees_with_the_c_engine_over_one_second():
    m, lay = load_mj_model(), layout()
    steps = int(round(SECONDS / m.opt.timestep))
    qpos0, ctrl = _standing_pose(m, lay), _torques(m, lay, steps)

    data = mujoco.MjData(m)
    data.qpos[:] = qpos0
    c_qpos = np.empty((steps, m.nq))
    contact_steps = 0
    for i in range(steps):
        data.ctrl[:] = ctrl[i]
        mujoco.mj_step(m, data)
        c_qpos[i] = data.qpos
        contact_steps += data.ncon > 0

    mx = mjx.put_model(m)
    dx = mjx.make_data(mx).replace(qpos=jnp.asarray(qpos0, jnp.float32))

    @jax.jit
    def run(dx, ctrl):
        def one(d, u):
            d = mjx.step(mx, d.replace(ctrl=u))
            return d, d.qpos
        return jax.lax.scan(one, dx, ctrl)[1]

    j_qpos = np.asarray(run(dx, jnp.asarray(ctrl, jnp.float32)))
    print(f"contact on {contact_steps} of {steps} steps")
    assert contact_steps > steps // 2, "the comparison should include foot contacts"
    joints = np.concatenate([lay.joint_qpos, lay.ankle_qpos])
    moved = np.ptp(c_qpos[:, joints], axis=0)
    assert moved.min() > 0.02, "every joint should move in the comparison"
    error = np.abs(j_qpos[:, joints] - c_qpos[:, joints]).max()
    root_error = np.abs(j_qpos[:, lay.root_qpos] - c_qpos[:, lay.root_qpos]).max()
    print(f"MJX vs C over {SECONDS} s: joints {error:.2e} rad, root {root_error:.2e}")
    assert error < JOINT_TOLERANCE_RAD, f"MJX vs C: max joint difference {error:.2e} rad"
    assert root_error < JOINT_TOLERANCE_RAD


def test_terrain_boxes_lie_under_the_footholds():
    from jexo.sim.terrain import from_footholds, stairs, surface_height

    ankle_x = np.array([0.0, 0.3, 0.58, 0.86, 1.14, 1.42])
    ground = np.array([0.0, 0.0, 0.16, 0.32, 0.48, 0.48])  # floor, 2 steps, landing
    boxes = from_footholds(ankle_x, ground)
    np.testing.assert_allclose(surface_height(boxes, ankle_x + 0.075), ground, atol=1e-9)
    # A built staircase: the n-th tread is n risers high.
    built = stairs(0.17, tread_m=0.28, steps=3, start_x=1.0)
    np.testing.assert_allclose(surface_height(built, [0.5, 1.14, 1.42, 1.70, 2.5]),
                               [0.0, 0.17, 0.34, 0.51, 0.51])

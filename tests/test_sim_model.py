"""The X2 + wearer model: anthropometry written into the MJCF, and MJX against MuJoCo's C engine."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jexo.sim import model_path
from jexo.sim.anthropometry import Body, segment_inertials
from jexo.sim.x2_model import apply_body, body_leaves, layout, load_mj_model, put_model

SECONDS = 1.0
# MJX in float64 against the C engine (float64), the same algorithm (Newton, 4 iterations):
# over 1000 steps with foot contacts, joint friction and damping they agree to ~4e-15 rad
# (AMD EPYC, XLA:CPU). Round-off (1e-16 per operation, grown ~20-fold by the contacts here)
# may grow 1e4 times more on another CPU and stay below this; a physics difference (1 % more
# joint damping moves the joints by >1e-4 rad, asserted) is far above it. In float32 the
# contacts amplify round-off to ~4e-4 rad, which would hide such differences.
JOINT_TOLERANCE_RAD = 1e-10

# MJX in float64 runs in its own process with JAX_ENABLE_X64=1: under the `jax.enable_x64`
# context manager alone part of the computation stays float32 (observed: 1.6e-2 rad).
MJX_FLOAT64 = textwrap.dedent("""
    import sys
    import jax
    import jax.numpy as jnp
    import numpy as np
    from mujoco import mjx
    from jexo.sim.x2_model import load_mj_model, without_terrain
    assert jax.config.jax_enable_x64
    inputs = np.load(sys.argv[1])
    mx = mjx.put_model(load_mj_model())
    if sys.argv[3] == "without_terrain":  # the level-ground model of jexo.sim.batch
        mx = without_terrain(mx)
        assert mjx.make_data(mx).contact.dist.shape == (4,)  # heels and toes on the floor
    dx = mjx.make_data(mx).replace(qpos=jnp.asarray(inputs["qpos0"]))

    @jax.jit
    def run(dx, ctrl):
        def one(d, u):
            d = mjx.step(mx, d.replace(ctrl=u))
            return d, d.qpos
        return jax.lax.scan(one, dx, ctrl)[1]

    qpos = np.asarray(run(dx, jnp.asarray(inputs["ctrl"])))
    assert qpos.dtype == np.float64, qpos.dtype
    np.save(sys.argv[2], qpos)
""")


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


def _c_engine(m, qpos0, ctrl):
    """qpos per step of MuJoCo's C engine, and the number of steps with a contact."""
    data = mujoco.MjData(m)
    data.qpos[:] = qpos0
    qpos = np.empty((len(ctrl), m.nq))
    contact_steps = 0
    for i, u in enumerate(ctrl):
        data.ctrl[:] = u
        mujoco.mj_step(m, data)
        qpos[i] = data.qpos
        contact_steps += data.ncon > 0
    return qpos, contact_steps


def _mjx_float64(qpos0, ctrl, tmp_path, model="full"):
    """qpos per step of MJX in float64 (a child process with JAX_ENABLE_X64=1); ``model``
    ``"without_terrain"``: the level-ground model (terrain boxes out of the pairs)."""
    inputs, output = tmp_path / "inputs.npz", tmp_path / f"qpos_{model}.npy"
    np.savez(inputs, qpos0=qpos0, ctrl=ctrl)
    env = dict(os.environ, JAX_ENABLE_X64="1", JAX_PLATFORMS="cpu")
    done = subprocess.run([sys.executable, "-c", MJX_FLOAT64, str(inputs), str(output), model],
                          env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-4000:]
    return np.load(output)


def test_mjx_agrees_with_the_c_engine_over_one_second(tmp_path):
    m, lay = load_mj_model(), layout()
    steps = int(round(SECONDS / m.opt.timestep))
    qpos0, ctrl = _standing_pose(m, lay), _torques(m, lay, steps)

    c_qpos, contact_steps = _c_engine(m, qpos0, ctrl)
    # The tolerance sees a physics difference: 1 % more joint damping moves the joints by
    # far more than it.
    damped = copy.copy(load_mj_model())  # the cached model stays as it is for later tests
    damped.dof_damping[:] *= 1.01
    assert load_mj_model().dof_damping.sum() < damped.dof_damping.sum()
    physics_change = np.abs(_c_engine(damped, qpos0, ctrl)[0] - c_qpos).max()
    assert physics_change > 1e3 * JOINT_TOLERANCE_RAD, physics_change

    j_qpos = _mjx_float64(qpos0, ctrl, tmp_path)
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


def test_level_ground_model_agrees_with_the_c_engine(tmp_path):
    # Level batches run without the 24 sphere-box pairs (jexo.sim.batch.for_terrain): the
    # same physics as the C engine's full model, where the parked boxes never collide.
    m, lay = load_mj_model(), layout()
    steps = int(round(SECONDS / m.opt.timestep))
    qpos0, ctrl = _standing_pose(m, lay), _torques(m, lay, steps)
    c_qpos, contact_steps = _c_engine(m, qpos0, ctrl)
    assert contact_steps > steps // 2
    pruned = _mjx_float64(qpos0, ctrl, tmp_path, model="without_terrain")
    error = np.abs(pruned - c_qpos).max()
    print(f"level-ground MJX vs C over {SECONDS} s: {error:.2e}")
    assert error < JOINT_TOLERANCE_RAD, f"level-ground MJX vs C: {error:.2e}"


def test_only_all_level_batches_drop_the_terrain_pairs():
    from mujoco import mjx

    from jexo.sim.batch import for_terrain
    from jexo.sim.terrain import all_parked, level, ramp, stairs

    assert all_parked(np.stack([level(), level()]))
    assert not all_parked(np.stack([level(), ramp(5.0)]))
    assert not all_parked(stairs(0.17, tread_m=0.28, steps=3, start_x=1.0))
    full = put_model()
    assert mjx.make_data(for_terrain(full, level=False)).contact.dist.shape == (28,)
    assert mjx.make_data(for_terrain(full, level=True)).contact.dist.shape == (4,)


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

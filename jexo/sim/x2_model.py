"""The X2 + wearer model on the accelerator: load, index, and rescale per subject.

Playground-style domain randomisation: a subject is a few numbers (:class:`Body`) that
:func:`body_leaves` turns into new values of the model's leaves (masses, centres of mass,
inertias, segment offsets, foot contact points); :func:`apply_body` writes them into an
``mjx.Model`` as a pure function, so a batch of subjects is ``vmap(apply_body, (None, 0))``
over stacked leaves and the rest of the model stays unbatched (``in_axes=None``).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from jexo.names import FOOT_LOADS, INTERACTION_TORQUES, JOINT_VELOCITIES, JOINTS
from jexo.sim import model_path
from jexo.sim.anthropometry import Body, foot_contacts, segment_inertials

FOOT_CONTACT_RADIUS_M = 0.025  # the heel and toe spheres in x2.xml
LEG_BODIES = ("thigh", "shank", "foot")
ANKLES = ("ankle_l", "ankle_r")
ROOT = ("root_x", "root_z", "root_pitch")
HARNESS = ("harness_x", "harness_z", "harness_pitch")
TERRAIN_BOXES = 6  # terrain_0 .. terrain_5 in x2.xml


@dataclasses.dataclass(frozen=True)
class Layout:
    """Addresses into qpos, qvel, ctrl, sensordata and the model's arrays (numpy ints)."""

    root_qpos: np.ndarray  # (3,) x, z, pitch
    root_dof: np.ndarray  # (3,)
    joint_qpos: np.ndarray  # (4,) JOINTS order
    joint_dof: np.ndarray  # (4,)
    ankle_qpos: np.ndarray  # (2,)
    ankle_dof: np.ndarray  # (2,)
    exo_act: np.ndarray  # (4,) JOINTS order
    human_act: np.ndarray  # (4,)
    ankle_act: np.ndarray  # (2,) the wearer's ankle torques
    harness_act: np.ndarray  # (3,)
    sensor_angle: np.ndarray  # (4,) sensordata index
    sensor_velocity: np.ndarray  # (4,)
    sensor_imu_quat: np.ndarray  # (4,) w, x, y, z
    sensor_torque: np.ndarray  # (4,)
    sensor_foot_load: np.ndarray  # (2,)
    body: dict  # name -> id
    foot_geoms: np.ndarray  # (2, 2) [side, heel/toe] geom ids
    sole_sites: np.ndarray  # (2,)
    terrain_geoms: np.ndarray  # (TERRAIN_BOXES,)


@functools.cache
def load_mj_model() -> mujoco.MjModel:
    """The MJCF of jexo/sim/assets/x2.xml as a MuJoCo C model (cached; do not mutate)."""
    return mujoco.MjModel.from_xml_path(str(model_path()))


@functools.cache
def layout() -> Layout:
    """Index maps of the model, by name (so the XML's element order is free)."""
    m = load_mj_model()

    def ids(kind, names):
        return np.array([mujoco.mj_name2id(m, kind, n) for n in names], dtype=np.int32)

    joint = mujoco.mjtObj.mjOBJ_JOINT
    sensor = mujoco.mjtObj.mjOBJ_SENSOR
    act = mujoco.mjtObj.mjOBJ_ACTUATOR

    def sensor_adr(names):
        return m.sensor_adr[ids(sensor, names)].astype(np.int32)

    imu = int(m.sensor_adr[mujoco.mj_name2id(m, sensor, "imu")])
    bodies = ["pelvis"] + [f"{b}_{s}" for b in LEG_BODIES for s in ("l", "r")]
    return Layout(
        root_qpos=m.jnt_qposadr[ids(joint, ROOT)],
        root_dof=m.jnt_dofadr[ids(joint, ROOT)],
        joint_qpos=m.jnt_qposadr[ids(joint, JOINTS)],
        joint_dof=m.jnt_dofadr[ids(joint, JOINTS)],
        ankle_qpos=m.jnt_qposadr[ids(joint, ANKLES)],
        ankle_dof=m.jnt_dofadr[ids(joint, ANKLES)],
        exo_act=ids(act, [f"exo_{j}" for j in JOINTS]),
        human_act=ids(act, [f"human_{j}" for j in JOINTS]),
        ankle_act=ids(act, [f"human_{a}" for a in ANKLES]),
        harness_act=ids(act, HARNESS),
        sensor_angle=sensor_adr(JOINTS),
        sensor_velocity=sensor_adr(JOINT_VELOCITIES),
        sensor_imu_quat=np.arange(imu, imu + 4, dtype=np.int32),
        sensor_torque=sensor_adr(INTERACTION_TORQUES),
        sensor_foot_load=sensor_adr(FOOT_LOADS),
        body={n: int(i) for n, i in zip(bodies, ids(mujoco.mjtObj.mjOBJ_BODY, bodies),
                                         strict=True)},
        foot_geoms=ids(mujoco.mjtObj.mjOBJ_GEOM,
                       ["heel_l", "toe_l", "heel_r", "toe_r"]).reshape(2, 2),
        sole_sites=ids(mujoco.mjtObj.mjOBJ_SITE, ["sole_l", "sole_r"]),
        terrain_geoms=ids(mujoco.mjtObj.mjOBJ_GEOM,
                          [f"terrain_{i}" for i in range(TERRAIN_BOXES)]),
    )


def put_model(impl: str = "jax") -> mjx.Model:
    """The default subject's model on the default device, for MJX backend ``impl``.

    This process's first device (mjx's own default, ``jax.devices()[0]``, belongs to process 0
    in a multi-process run).
    """
    return mjx.put_model(load_mj_model(), impl=impl, device=jax.local_devices()[0])


def without_terrain(model: mjx.Model) -> mjx.Model:
    """``model`` with its terrain boxes out of every collision pair (the floor plane stays).

    For batches on level ground, whose boxes are parked out of reach: MJX computes every
    candidate pair and solves every contact row each step whether in reach or not, so the 24
    sphere-box pairs cost ~60 % of a level step on XLA:CPU; pruning them changes nothing the
    feet can touch (the rollout agrees to float32 rounding, tests/test_sim.py).
    """
    affinity = np.array(model.geom_conaffinity)
    affinity[layout().terrain_geoms] = 0
    return model.replace(geom_conaffinity=affinity)


def body_leaves(body: Body) -> dict[str, np.ndarray]:
    """The model leaves (float32 numpy) that make the model the given subject's.

    Keys: ``mass (7,)``, ``ipos (7, 3)``, ``inertia (7, 3)`` for pelvis, thighs, shanks, feet
    (:attr:`Layout.body` order); ``shank_pos_z``, ``foot_pos_z`` (segment offsets along -z);
    ``contact_pos (2, 3)`` heel and toe sphere centres in the foot frame; ``sole_pos (3,)``;
    ``leg_length`` hip to sole (m), for the initial standing height.
    """
    seg = segment_inertials(body)
    names = ["pelvis"] + [b for b in LEG_BODIES for _ in range(2)]
    mass = np.array([seg[n][0] for n in names])
    ipos = np.array([[seg[n][1][0], 0.0, seg[n][1][1]] for n in names])
    iyy = np.array([seg[n][2] for n in names])
    inertia = np.stack([iyy, iyy, 0.2 * iyy], axis=1)  # only I_yy acts in the sagittal plane
    heel, toe = foot_contacts(body, FOOT_CONTACT_RADIUS_M)
    foot_com = seg["foot"][1]
    leaves = {
        "mass": mass,
        "ipos": ipos,
        "inertia": inertia,
        "shank_pos_z": np.array(-body.thigh_m),
        "foot_pos_z": np.array(-body.shank_m),
        "contact_pos": np.array([[heel[0], 0.0, heel[1]], [toe[0], 0.0, toe[1]]]),
        "sole_pos": np.array([foot_com[0], 0.0, -body.ankle_height_m]),
        "leg_length": np.array(body.thigh_m + body.shank_m + body.ankle_height_m),
    }
    return {k: v.astype(np.float32) for k, v in leaves.items()}


def default_leg_length() -> float:
    """Hip-to-sole length of the subject that x2.xml is written for (m)."""
    return float(body_leaves(Body())["leg_length"])


def apply_body(model: mjx.Model, leaves: dict) -> mjx.Model:
    """The model with one subject's leaves written in (pure; vmap over stacked leaves)."""
    lay = layout()
    bodies = np.array(list(lay.body.values()))
    shanks = np.array([lay.body["shank_l"], lay.body["shank_r"]])
    feet = np.array([lay.body["foot_l"], lay.body["foot_r"]])
    dtype = model.body_mass.dtype
    body_pos = model.body_pos.at[shanks, 2].set(leaves["shank_pos_z"].astype(dtype))
    body_pos = body_pos.at[feet, 2].set(leaves["foot_pos_z"].astype(dtype))
    geom_pos = model.geom_pos
    for side in range(2):
        geom_pos = geom_pos.at[lay.foot_geoms[side]].set(leaves["contact_pos"].astype(dtype))
    site_pos = model.site_pos.at[lay.sole_sites].set(
        jnp.broadcast_to(leaves["sole_pos"].astype(dtype), (2, 3)))
    return model.tree_replace({
        "body_mass": model.body_mass.at[bodies].set(leaves["mass"].astype(dtype)),
        "body_ipos": model.body_ipos.at[bodies].set(leaves["ipos"].astype(dtype)),
        "body_inertia": model.body_inertia.at[bodies].set(leaves["inertia"].astype(dtype)),
        "body_pos": body_pos,
        "geom_pos": geom_pos,
        "site_pos": site_pos,
    })


def stack_leaves(leaves: list[dict]) -> dict[str, np.ndarray]:
    """Stack per-subject leaves along a new leading (condition) axis."""
    return {k: np.stack([leaf[k] for leaf in leaves]) for k in leaves[0]}

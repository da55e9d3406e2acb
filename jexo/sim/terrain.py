"""Terrain variants as data: level/treadmill, ramps and stairs from the model's 6 boxes.

x2.xml holds a floor plane and :data:`TERRAIN_BOXES` box geoms. A terrain is a
``(TERRAIN_BOXES, 5)`` array of boxes ``(centre x, centre z, half length, half height,
pitch)`` in metres and radians (pitch positive raises the box's front end); :func:`apply_terrain`
writes it into an ``mjx.Model`` (pure, so terrains batch as data like subjects do). Boxes a
terrain does not need are parked far behind and below the walker. Heights are the top surface
above the floor under a given x (:func:`surface_height`), used for the harness path.

Treadmill walking is level ground with the harness trolley moving at the belt speed (a
Galilean change of frame: the belt carries the stance foot back, here the trolley carries the
pelvis forward; the joint motion is the same).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from jexo.sim.x2_model import TERRAIN_BOXES, layout

PARKED_BOX = (-50.0, -10.0, 0.1, 0.1, 0.0)  # out of reach of the feet
TERRAINS = ("level", "ramp_up", "ramp_down", "stairs_up", "stairs_down")


def level() -> np.ndarray:
    """Level ground (the floor plane only)."""
    return np.tile(np.array(PARKED_BOX, np.float32), (TERRAIN_BOXES, 1))


def all_parked(terrains) -> bool:
    """Whether every terrain in ``terrains`` (..., TERRAIN_BOXES, 5) has all boxes parked
    (level ground: :func:`jexo.sim.x2_model.without_terrain` may run it)."""
    terrains = np.asarray(terrains, np.float32)
    return bool(np.all(terrains == np.array(PARKED_BOX, np.float32)))


def ramp(incline_deg: float, start_x: float = 0.6, length_m: float = 4.0) -> np.ndarray:
    """A ramp starting at ``start_x`` rising (positive incline) or falling along +x.

    A descending ramp starts on a platform at the ramp's top height, so the walker starts up
    there and walks down onto the floor.
    """
    boxes = level()
    pitch = np.deg2rad(incline_deg)
    rise = length_m * np.tan(abs(pitch))
    thickness = 0.5
    mid_x = start_x + 0.5 * length_m
    # The slab's top surface passes through the ramp's centre line.
    centre_z = 0.5 * rise - 0.5 * thickness / np.cos(pitch)
    boxes[0] = (mid_x, centre_z, 0.5 * length_m / np.cos(pitch), 0.5 * thickness, pitch)
    if incline_deg < 0:  # the platform the descent starts from
        boxes[1] = (start_x - 2.0, rise - 0.5 * thickness, 2.0, 0.5 * thickness, 0.0)
    return boxes


def stairs(rise_m: float, tread_m: float = 0.28, steps: int = 5, start_x: float = 0.5,
           up: bool = True) -> np.ndarray:
    """A staircase of ``steps`` steps (rise, tread in m) starting at ``start_x``.

    Ascending: steps rise from the floor and end on a landing. Descending: the walker starts
    on a landing at the top and the steps go down to the floor. At most 5 steps + 1 landing.
    """
    if not 1 <= steps <= TERRAIN_BOXES - 1:
        raise ValueError(f"stairs: 1..{TERRAIN_BOXES - 1} steps, got {steps}")
    boxes = level()
    top = rise_m * steps
    for i in range(steps):
        height = rise_m * (i + 1) if up else top - rise_m * i
        x0 = start_x + i * tread_m if up else start_x + (i - 1) * tread_m
        boxes[i] = (x0 + 0.5 * tread_m, 0.5 * height, 0.5 * tread_m, 0.5 * height, 0.0)
    if up:
        landing_x = start_x + steps * tread_m + 1.5
    else:
        landing_x = start_x - tread_m - 1.5
    boxes[steps] = (landing_x, 0.5 * top, 1.5, 0.5 * top, 0.0)
    return boxes


def from_footholds(ankle_x, surface_z, tread_m: float = 0.28,
                   foot_centre_m: float = 0.075) -> np.ndarray:
    """Boxes under a walker's planned footholds (stairs from the synthetic planner).

    ``ankle_x``, ``surface_z``: stance ankle x [m] and the ground height under it [m], any
    order. Footholds above the floor get a box one tread long centred on the foot
    (``foot_centre_m`` ahead of the ankle); consecutive footholds at one height (a landing)
    share one box, and the first and last boxes extend 1.5 m outwards (the start platform of
    a descent, the top landing of an ascent). Raises ValueError beyond 6 boxes.
    """
    order = np.argsort(ankle_x)
    x = np.asarray(ankle_x, np.float64)[order] + foot_centre_m
    z = np.round(np.asarray(surface_z, np.float64)[order], 3)
    groups = []  # [x_first, x_last, height]
    for xi, zi in zip(x, z, strict=True):
        if groups and abs(groups[-1][2] - zi) < 0.01:
            groups[-1][1] = xi
        else:
            groups.append([xi, xi, zi])
    raised = [g for g in groups if g[2] > 0.01]
    if len(raised) > TERRAIN_BOXES:
        raise ValueError(f"{len(raised)} foothold levels; the model has {TERRAIN_BOXES} boxes")
    boxes = level()
    for i, (first, last, height) in enumerate(raised):
        lo, hi = first - 0.5 * tread_m, last + 0.5 * tread_m
        if groups.index([first, last, height]) == 0:
            lo -= 1.5
        if groups.index([first, last, height]) == len(groups) - 1:
            hi += 1.5
        boxes[i] = (0.5 * (lo + hi), 0.5 * height, 0.5 * (hi - lo), 0.5 * height, 0.0)
    return boxes


def ramp_from_footholds(ankle_x, surface_z, incline_deg: float,
                        foot_centre_m: float = 0.075) -> np.ndarray:
    """One ramp slab (and the platform a descent starts from) under planned footholds.

    The footholds ``(ankle_x, surface_z)`` start level and then follow a slope of
    ``incline_deg``; the ramp starts where the surface leaves the start height (projected
    back along the slope) and runs on beyond the last foothold (a descent ends buried in
    the floor, where the footholds reach it).
    """
    order = np.argsort(ankle_x)
    x = np.asarray(ankle_x, np.float64)[order] + foot_centre_m
    z = np.asarray(surface_z, np.float64)[order]
    slope = np.tan(np.radians(incline_deg))
    moved = np.flatnonzero(np.abs(z - z[0]) > 0.005)
    if not len(moved) or abs(slope) < 1e-6:
        return level()
    first = moved[0]
    start_x = x[first] - (z[first] - z[0]) / slope
    length = (x[-1] - start_x) + 2.0
    boxes = level()
    pitch = np.arctan(slope)
    thickness = 0.5
    mid_x = start_x + 0.5 * length
    top_mid = z[0] + slope * 0.5 * length  # the slab's top surface at its centre
    boxes[0] = (mid_x, top_mid - 0.5 * thickness / np.cos(pitch),
                0.5 * length / np.cos(pitch), 0.5 * thickness, pitch)
    if z[0] > 0.01:  # the platform a descent starts from
        boxes[1] = (start_x - 2.0, z[0] - 0.5 * thickness, 2.0, 0.5 * thickness, 0.0)
    return boxes


def make_terrain(kind: str, **kwargs) -> np.ndarray:
    """A terrain by name (:data:`TERRAINS`) with its defaults: 5 deg ramps, 16 cm stairs."""
    if kind == "level":
        return level()
    if kind in ("ramp_up", "ramp_down"):
        incline = kwargs.pop("incline_deg", 5.0)
        return ramp(incline if kind == "ramp_up" else -incline, **kwargs)
    if kind in ("stairs_up", "stairs_down"):
        return stairs(kwargs.pop("rise_m", 0.16), up=kind == "stairs_up", **kwargs)
    raise ValueError(f"unknown terrain {kind!r}; known: {', '.join(TERRAINS)}")


def surface_height(boxes: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Height [m] of the highest surface (floor or box top) under each x (numpy)."""
    x = np.asarray(x, np.float64)[..., None]
    cx, cz, hx, hz, pitch = (boxes[:, i] for i in range(5))
    along = (x - cx) / np.cos(pitch)
    inside = np.abs(along) <= hx
    top = cz + hz / np.cos(pitch) + (x - cx) * np.tan(pitch)
    return np.maximum(0.0, np.where(inside, top, -np.inf).max(axis=-1))


def apply_terrain(model: mjx.Model, boxes) -> mjx.Model:
    """The model with its terrain boxes placed as ``boxes`` says (pure; vmap over terrains)."""
    geoms = layout().terrain_geoms
    dtype = model.geom_pos.dtype
    boxes = jnp.asarray(boxes, dtype)
    cx, cz, hx, hz, pitch = (boxes[:, i] for i in range(5))
    zeros = jnp.zeros_like(cx)
    pos = jnp.stack([cx, zeros, cz], axis=1)
    size = jnp.stack([hx, jnp.full_like(cx, 0.5), hz], axis=1)
    # Positive pitch raises the front (+x) end: a rotation about -y.
    quat = jnp.stack([jnp.cos(pitch / 2), zeros, -jnp.sin(pitch / 2), zeros], axis=1)
    return model.tree_replace({
        "geom_pos": model.geom_pos.at[geoms].set(pos),
        "geom_size": model.geom_size.at[geoms].set(size),
        "geom_quat": model.geom_quat.at[geoms].set(quat),
        "geom_rbound": model.geom_rbound.at[geoms].set(jnp.linalg.norm(size, axis=1)),
    })

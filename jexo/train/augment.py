"""CPM data augmentation: interpolate (features, kinematics) pairs between nearby conditions.

Paper Sec. II-C: "weighted interpolation of feature/kinematics pairs by the features'
Euclidean distance, to fill the feature space (e.g. moderate step heights between stairs and
level walking)". Here: for a random anchor sample, the partner is drawn from the ``k``
nearest samples (Euclidean distance over the normalised features) that belong to a
*different* condition; the new pair is ``(1 - w) * anchor + w * partner`` for features and
kinematics alike, with ``w ~ U(0, 1)``. The phase (cos, sin) enters the distance, so
partners sit at nearly the same gait phase and interpolating their joint angles is
meaningful; the interpolated phase vector is put back on the unit circle.

Beyond the paper, :func:`warp_pairs` makes pairs that answer a therapist's command the way
gait does, by kinematics instead of blending: a level-walking sample's four joint angles go
through forward kinematics to both ankles (relative to the hip), the ankle paths are warped
(the ankles' forward separation scaled by ``s`` about their midpoint, the hip lowered or
raised so the supporting leg keeps its length: step length ``s l``; the higher ankle raised
above the lower one by ``k``: clearance ``k c``, step height ``k h``) and inverse kinematics
gives the angles back; the joint velocities follow by the chain rule (central differences
along the sample's own angular velocity) times a cadence factor ``r`` (the same stride
shape done faster: step velocity ``s r v``). The targets are drawn uniformly over the
therapist's ranges (:data:`jexo.names.COMMAND_RANGES`), so the CPM sees every feature move
on its own, with the kinematics that go with it.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import numpy as np

from jexo.names import CHANNELS, COMMAND_RANGES, FEATURES, SIDES, TRIAL_CONDITIONS
from jexo.x2_constants import SHANK_LENGTH_M, THIGH_LENGTH_M


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
    """Switch and size of the CPM augmentation (the paper gives no numbers)."""

    enabled: bool = True
    ratio: float = 0.5  # new samples per original training sample
    neighbours: int = 8  # partner drawn among this many nearest other-condition samples
    chunk: int = 512  # anchors per distance block (memory: chunk x n floats)
    # Kinematic warps (warp_pairs): new samples per original training sample (0: none).
    warp_ratio: float = 1.0
    warp_share: float = 0.75  # chance that each of step length, clearance, cadence is warped
    length_scale: tuple[float, float] = (0.4, 2.5)  # bounds of s (step length factor)
    lift_scale: tuple[float, float] = (0.3, 3.0)  # bounds of k (clearance factor)
    rate_scale: tuple[float, float] = (0.4, 2.5)  # bounds of r (cadence factor)
    stride_time_s: tuple[float, float] = (0.8, 6.0)  # r keeps the stride time l / v in here


class AugmentedPairs(NamedTuple):
    """New samples and where they came from (rows of the original arrays)."""

    features: np.ndarray  # (k, 12)
    kinematics: np.ndarray  # (k, 8)
    anchor: np.ndarray  # (k,) int, row of the first parent
    partner: np.ndarray  # (k,) int, row of the second parent (another condition)


def _phase_columns() -> list[tuple[int, int]]:
    return [(FEATURES.index(f"phase_cos_{s}"), FEATURES.index(f"phase_sin_{s}")) for s in SIDES]


def interpolate_pairs(features: np.ndarray, kinematics: np.ndarray, condition: np.ndarray,
                      cfg: AugmentConfig, key: jax.Array) -> AugmentedPairs:
    """New (features, kinematics) pairs interpolated across conditions.

    Args:
        features: ``(n, 12)`` normalised features (FEATURES order).
        kinematics: ``(n, 8)`` targets in any consistent units.
        condition: ``(n,)`` condition label of each sample (any hashable values).
        cfg: the augmentation config.
        key: PRNG key.

    Returns:
        :class:`AugmentedPairs` with ``round(cfg.ratio * n)`` rows; empty when augmentation
        is disabled or all samples share one condition. The parents' rows let a caller
        give an augmented sample only to members that may see both parents.
    """
    n = features.shape[0]
    count = int(round(cfg.ratio * n)) if cfg.enabled else 0
    _, codes = np.unique(condition, return_inverse=True)
    if count == 0 or codes.max(initial=0) == 0:
        none = np.zeros(0, np.int64)
        return AugmentedPairs(features[:0].copy(), kinematics[:0].copy(), none, none)
    k_anchor, k_partner, k_weight = jax.random.split(key, 3)
    anchors = np.asarray(jax.random.randint(k_anchor, (count,), 0, n))
    choice = np.asarray(jax.random.randint(k_partner, (count,), 0, cfg.neighbours))
    weight = np.asarray(jax.random.uniform(k_weight, (count, 1)), np.float64)

    feats = np.asarray(features, np.float64)
    sq_norm = np.sum(feats**2, axis=1)
    partners = np.empty(count, np.int64)
    for start in range(0, count, cfg.chunk):
        a = anchors[start:start + cfg.chunk]
        d2 = sq_norm[a, None] + sq_norm[None, :] - 2.0 * feats[a] @ feats.T
        d2[codes[a][:, None] == codes[None, :]] = np.inf  # partners from other conditions
        k = min(cfg.neighbours, n - 1)
        nearest = np.argpartition(d2, k - 1, axis=1)[:, :k]
        near_d2 = np.take_along_axis(d2, nearest, axis=1)
        order = near_d2.argsort(axis=1)
        nearest = np.take_along_axis(nearest, order, axis=1)
        # Fewer than k other-condition samples: choose among the finite ones only.
        finite = np.maximum(np.isfinite(near_d2).sum(axis=1), 1)
        pick = choice[start:start + len(a)] % finite
        partners[start:start + cfg.chunk] = nearest[np.arange(len(a)), pick]

    new_f = (1.0 - weight) * feats[anchors] + weight * feats[partners]
    kin = np.asarray(kinematics, np.float64)
    new_k = (1.0 - weight) * kin[anchors] + weight * kin[partners]
    for c, s in _phase_columns():
        norm = np.maximum(np.hypot(new_f[:, c], new_f[:, s]), 1e-9)
        new_f[:, c] /= norm
        new_f[:, s] /= norm
    return AugmentedPairs(new_f.astype(features.dtype), new_k.astype(kinematics.dtype),
                          anchors.astype(np.int64), partners)


# --- kinematic warps ------------------------------------------------------------------------

SOFT_M = 0.005  # width of the smooth "which ankle is higher" switch
SUPPORT_M = 0.01  # width of the smooth "which leg supports the hip" weighting
FD_STEP_S = 1e-4  # central-difference step along the sample's own motion
TRUNK = CHANNELS.index("trunk")  # the window channel warp_pairs wants as ``trunk``
ANGLES = slice(0, 4)  # hip_l, hip_r, knee_l, knee_r in OUTPUTS / JOINTS order
_KIND = {k: [FEATURES.index(f"{k}_{s}") for s in SIDES] for k in
         ("step_height", "step_length", "step_clearance", "step_velocity")}


def _softplus(u, width):
    return width * np.logaddexp(0.0, u / width)


def _leg_ik(x, z, a, b):
    """Absolute thigh angle (from the downward vertical) and knee flexion reaching (x, z)."""
    d = np.clip(np.hypot(x, z), np.abs(a - b) + 1e-6, (a + b) * 0.9999)
    knee = np.pi - np.arccos(np.clip((a * a + b * b - d * d) / (2 * a * b), -1.0, 1.0))
    thigh = np.arctan2(x, -z) + np.arccos(np.clip((a * a + d * d - b * b) / (2 * a * d),
                                                  -1.0, 1.0))
    return thigh, knee


def _ankles(angles, trunk, a, b):
    """Both ankles relative to the hip (FK of :mod:`jexo.data.kinematics`): (2, n) x and z."""
    thigh = angles[:, 0:2] - trunk[:, None]
    shank = thigh - angles[:, 2:4]
    x = a[:, None] * np.sin(thigh) + b[:, None] * np.sin(shank)
    z = -a[:, None] * np.cos(thigh) - b[:, None] * np.cos(shank)
    return x, z


def warp_angles(angles: np.ndarray, trunk: np.ndarray, length_factor: np.ndarray,
                lift_factor: np.ndarray, thigh: np.ndarray, shank: np.ndarray) -> np.ndarray:
    """Joint angles (n, 4) whose ankles are the warped ankles of ``angles`` (module doc).

    The warp is applied as a change (IK of the warped ankles minus IK of the original ones),
    so factors of 1 give the angles back exactly, also where the logged knee is noisy.
    """
    x, z = _ankles(angles, trunk, thigh, shank)
    k = lift_factor[:, None]
    u = z[:, 0] - z[:, 1]  # left above right
    zw = z + (k - 1.0) * np.stack([_softplus(u, SOFT_M), _softplus(-u, SOFT_M)], axis=1)
    mid = x.mean(axis=1, keepdims=True)
    xw = mid + length_factor[:, None] * (x - mid)
    # The supporting (lower) leg keeps its hip-ankle distance: the hip drops for longer steps.
    r = np.hypot(x, zw)
    height = -zw
    new_height = np.sqrt(np.maximum(r * r - xw * xw, (0.2 * r) ** 2))
    low = -zw / SUPPORT_M
    w = np.exp(low - low.max(axis=1, keepdims=True))
    drop = ((height - new_height) * w).sum(axis=1, keepdims=True) / w.sum(axis=1, keepdims=True)
    zw = zw + drop
    out = np.array(angles, np.float64, copy=True)
    for leg in (0, 1):
        t_new, k_new = _leg_ik(xw[:, leg], zw[:, leg], thigh, shank)
        t_old, k_old = _leg_ik(x[:, leg], z[:, leg], thigh, shank)
        out[:, leg] += t_new - t_old
        out[:, 2 + leg] += k_new - k_old
    return out


def _end_slope(signal: np.ndarray, samples: int = 10, rate_hz: float = 100.0) -> np.ndarray:
    """Least-squares slope [1/s] of the last ``samples`` of each row (IMU noise averaged)."""
    tail = signal[:, -samples:]
    t = (np.arange(tail.shape[1]) - (tail.shape[1] - 1) / 2) / rate_hz
    return (tail - tail.mean(axis=1, keepdims=True)) @ t / (t @ t)


class WarpedPairs(NamedTuple):
    """Warped samples (physical units) and the training rows they came from."""

    features: np.ndarray  # (k, 12)
    kinematics: np.ndarray  # (k, 8)
    source: np.ndarray  # (k,) int, row of the original sample


def warp_pairs(features: np.ndarray, kinematics: np.ndarray, trunk: np.ndarray,
               condition: np.ndarray, cfg: AugmentConfig, key: jax.Array,
               thigh_m: float = THIGH_LENGTH_M, shank_m: float = SHANK_LENGTH_M) -> WarpedPairs:
    """New (features, kinematics) pairs by kinematic warps of level-walking samples.

    Args:
        features: ``(n, 12)`` physical features (FEATURES order).
        kinematics: ``(n, 8)`` physical joint angles and velocities (OUTPUTS order).
        trunk: ``(n, 30)`` the trunk pitch channel of each sample's window [rad] (its last
            value and its rate over the last 100 ms enter the kinematics).
        condition: ``(n,)`` index into :data:`jexo.names.TRIAL_CONDITIONS`; only level
            walking is warped (stairs and ramps tie the foot heights to the terrain).
        cfg: the augmentation config (``warp_ratio`` and the factor bounds).
        key: PRNG key.
        thigh_m, shank_m: segment lengths for the kinematics. The warp is invariant to a
            common scale of both (FK and IK scale together), so the X2's proportions serve
            every subject whose segments scale with height.

    Returns:
        :class:`WarpedPairs` with ``round(cfg.warp_ratio * n)`` rows (none without level
        walking or with ``warp_ratio`` 0).
    """
    n = len(features)
    level = np.flatnonzero(np.asarray(condition) == TRIAL_CONDITIONS.index("level"))
    count = int(round(cfg.warp_ratio * n)) if cfg.enabled else 0
    if count == 0 or len(level) == 0:
        return WarpedPairs(features[:0].copy(), kinematics[:0].copy(), np.zeros(0, np.int64))
    k_src, k_on, k_target = jax.random.split(key, 3)
    source = level[np.asarray(jax.random.randint(k_src, (count,), 0, len(level)))]
    on = np.asarray(jax.random.bernoulli(k_on, cfg.warp_share, (count, 3)))
    target = np.asarray(jax.random.uniform(k_target, (count, 3)), np.float64)
    f = np.asarray(features, np.float64)[source]
    kin = np.asarray(kinematics, np.float64)[source]

    def factor(kind, column, bounds, current):
        low, high = COMMAND_RANGES[kind]
        wanted = low + (high - low) * target[:, column]
        ratio = wanted / np.maximum(np.abs(current), 1e-3)
        return np.where(on[:, column], np.clip(ratio, *bounds), 1.0)

    s = factor("step_length", 0, cfg.length_scale, f[:, _KIND["step_length"]].mean(axis=1))
    k = factor("step_clearance", 1, cfg.lift_scale, f[:, _KIND["step_clearance"]].mean(axis=1))
    v = f[:, _KIND["step_velocity"]].mean(axis=1)
    r = factor("step_velocity", 2, cfg.rate_scale, s * v)
    stride_s = f[:, _KIND["step_length"]].mean(axis=1) / np.maximum(v, 1e-3)
    r = np.clip(r, stride_s / cfg.stride_time_s[1], stride_s / cfg.stride_time_s[0])

    pitch = np.asarray(trunk, np.float64)[source]
    trunk, d_trunk = pitch[:, -1], _end_slope(pitch)
    a, b = np.full(count, thigh_m), np.full(count, shank_m)
    angles, velocity = kin[:, ANGLES], kin[:, 4:8]

    def warped(step):
        return warp_angles(angles + step * velocity, trunk + step * d_trunk, s, k, a, b)

    new_kin = np.concatenate([warped(0.0), r[:, None] * (warped(FD_STEP_S) - warped(-FD_STEP_S))
                              / (2 * FD_STEP_S)], axis=1)
    new_f = f.copy()
    new_f[:, _KIND["step_length"]] *= s[:, None]
    new_f[:, _KIND["step_clearance"]] *= k[:, None]
    new_f[:, _KIND["step_height"]] *= k[:, None]
    new_f[:, _KIND["step_velocity"]] *= (s * r)[:, None]
    return WarpedPairs(new_f.astype(features.dtype), new_kin.astype(kinematics.dtype),
                       source.astype(np.int64))

"""What the X2 logs while a subject walks: jittery 333 Hz samples of noisy sensors.

- Timing: CORC's 3 ms loop (333 Hz) with ~0.1 ms jitter and occasional late cycles
  (0.3-1.5 ms), timestamps at microsecond resolution.
- Encoders: hip and knee angles with white noise (~0.02 deg; the motor encoder behind a
  122.5:1 gear resolves far finer) and drive-side velocities (numerical derivative + noise).
- Backpack IMU: trunk pitch with a per-trial bias (~0.5 deg) and white noise (~0.15 deg).
- Foot plates (FSR): vertical load from body + exoskeleton weight and the pelvis' vertical
  acceleration (the double-humped ground reaction of real gait), shared between the feet
  over double support (the landing foot loads quickly, the trailing foot unloads); per-foot
  gain and offset errors and noise as FSRs have.
- Interaction torques (strain gauges): in ``transparent`` the residual of imperfect
  transparency (uncompensated link inertia and friction, a few Nm); in ``assist`` an
  impedance-like torque pulling towards a reference that leads the wearer by a few percent
  of the stride (stiffness per gait phase, like the paper's 4-phase state machine), so the
  interaction power is negative (assistance, paper Sec. III); plus gauge bias and noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jexo import names
from jexo.names import SENSOR_RATE_HZ
from jexo.x2_constants import (
    COULOMB_FRICTION_NM,
    D_S,
    K_S,
    MASS_BACKPACK_KG,
    MASS_FOOT_KG,
    MASS_LOWER_SHANK_KG,
    MASS_LOWER_THIGH_KG,
    MASS_UPPER_SHANK_KG,
    MASS_UPPER_THIGH_KG,
    TORQUE_LIMIT_NM,
    VISCOUS_FRICTION_NMS_RAD,
)

GRAVITY = 9.81
EXO_MASS_KG = MASS_BACKPACK_KG + 2 * (MASS_UPPER_THIGH_KG + MASS_LOWER_THIGH_KG
                                      + MASS_UPPER_SHANK_KG + MASS_LOWER_SHANK_KG + MASS_FOOT_KG)


@dataclass(frozen=True)
class SensorConfig:
    """Noise, bias and timing of the X2's sensors (realistic magnitudes, see module doc)."""

    rate_hz: float = SENSOR_RATE_HZ
    jitter_s: float = 1.0e-4
    late_probability: float = 0.005  # a cycle that comes 0.3-1.5 ms late
    encoder_noise_rad: float = np.radians(0.02)
    velocity_noise_rad_s: float = 0.02
    imu_noise_rad: float = np.radians(0.15)
    imu_bias_rad: float = np.radians(0.5)
    loading_time_s: float = 0.006  # time constant of the landing foot's load rise
    fsr_gain_sd: float = 0.1
    fsr_offset_n: float = 20.0
    fsr_noise_n: float = 5.0
    torque_noise_nm: float = 0.3
    torque_bias_nm: float = 0.5
    transparency_residual: float = 0.15  # fraction of inertia and friction not compensated
    assist_lead: float = 0.1  # reference lead, fraction of the stride (at most 0.15 s)
    assist_damping: float = 0.1  # x D_S (damping towards a leading velocity resists)
    assist_stiffness: tuple = (0.6, 0.4, 0.3, 0.5)  # x K_S in loading, stance, swing, late


def sample_times(duration_s: float, rng: np.random.Generator,
                 config: SensorConfig = SensorConfig()) -> np.ndarray:
    """Logged sample times [s]: the nominal 3 ms grid, jitter and occasional late cycles.

    Rounded to the log's microsecond resolution and strictly increasing.
    """
    period = 1.0 / config.rate_hz
    n = int(duration_s * config.rate_hz)
    jitter = np.clip(rng.normal(0.0, config.jitter_s, n), -0.3 * period, 0.3 * period)
    late = rng.random(n) < config.late_probability
    jitter = jitter + late * rng.uniform(0.1, 0.5, n) * period  # the next cycle is on time
    t = np.round(np.arange(n) * period + jitter, 6)
    return t - t[0]


def foot_loads(t, motion: dict, events: dict, mass_kg: float, rng,
               config: SensorConfig = SensorConfig()) -> dict[str, np.ndarray]:
    """FSR readings (fsr_l, fsr_r) from contact, weight shift and vertical acceleration.

    ``events``: ``heel_strikes`` and ``toe_offs`` per leg (s), as from
    :func:`jexo.data.synthetic.intent.gait_events`.
    """
    z = motion["pelvis_z"]
    accel = np.gradient(np.gradient(z, t), t)
    # The centre of mass moves more smoothly than the pelvis (trunk, arms, soft tissue,
    # shoes): average over ~60 ms and keep the load within walking's 0.6-1.6 body weights.
    width = max(1, int(0.06 / np.median(np.diff(t))))
    accel = np.convolve(accel, np.ones(width) / width, mode="same")
    total = (mass_kg + EXO_MASS_KG) * (GRAVITY + np.clip(accel, -0.4 * GRAVITY, 0.6 * GRAVITY))
    share = {s: motion[f"contact_{s}"].astype(np.float64) for s in names.SIDES}
    for side, other in (("l", "r"), ("r", "l")):
        toe_offs = events["toe_offs"][other]
        for strike in events["heel_strikes"][side]:
            k = np.searchsorted(toe_offs, strike)
            if k == len(toe_offs):
                continue
            a, b = np.searchsorted(t, [strike, toe_offs[k]])
            since = t[a:b] - strike
            u = since / (toe_offs[k] - strike)
            # The landing foot takes its share within tens of milliseconds (the heel-strike
            # transient), the trailing foot sheds the load gradually (push-off) until toe-off.
            landing, trailing = 1.0 - np.exp(-since / config.loading_time_s), 1.0 - u
            share[side][a:b] = landing / (landing + trailing)
            share[other][a:b] = trailing / (landing + trailing)
    out = {}
    for side in names.SIDES:
        gain = 1.0 + config.fsr_gain_sd * rng.normal()
        offset = abs(config.fsr_offset_n * rng.normal())
        load = gain * total * share[side] + offset
        out[f"fsr_{side}"] = np.maximum(load + config.fsr_noise_n * rng.normal(size=len(t)), 0.0)
    return out


def interaction_torques(t, motion: dict, stride_time, controller: str, rng,
                        config: SensorConfig = SensorConfig()) -> dict:
    """Strain-gauge torques per joint (``tau_hip_l``, ...) for a controller condition."""
    inertia = {"hip": 0.35, "knee": 0.08}  # kg m^2 of X2 links about the joint (approx.)
    out = {}
    for j, joint in enumerate(names.JOINTS):
        kind, side = joint.split("_")
        angle = motion[joint]
        vel = np.gradient(angle, t)
        acc = np.gradient(vel, t)
        viscous, coulomb = VISCOUS_FRICTION_NMS_RAD[j], COULOMB_FRICTION_NM[j]
        residual = config.transparency_residual * (
            inertia[kind] * acc + viscous * vel + coulomb * np.tanh(vel / 0.05))
        tau = residual
        if controller == "assist":
            lead = np.minimum(config.assist_lead * stride_time, 0.15)
            ref = np.interp(t + lead, t, angle)
            dref = np.interp(t + lead, t, vel)
            phase = motion[f"stride_fraction_{side}"]
            stance = motion[f"contact_{side}"]
            k = np.select([stance & (phase < 0.15), stance, phase < 0.8],
                          config.assist_stiffness[:3], config.assist_stiffness[3])
            tau = tau + k * K_S[j] * (angle - ref) + config.assist_damping * D_S[j] * (vel - dref)
        bias = config.torque_bias_nm * rng.normal()
        noise = config.torque_noise_nm * rng.normal(size=len(t))
        out[f"tau_{joint}"] = np.clip(tau + bias + noise, -TORQUE_LIMIT_NM, TORQUE_LIMIT_NM)
    return out


def log_columns(t, motion: dict, events: dict, mass_kg: float, stride_time, controller: str,
                rng, config: SensorConfig = SensorConfig()) -> dict[str, np.ndarray]:
    """All log columns (:data:`jexo.names.LOG_COLUMNS` without event marks) at times ``t``."""
    cols = {"time": t}
    for joint in names.JOINTS:
        cols[joint] = motion[joint] + config.encoder_noise_rad * rng.normal(size=len(t))
        cols["d" + joint] = (np.gradient(motion[joint], t)
                             + config.velocity_noise_rad_s * rng.normal(size=len(t)))
    cols["trunk"] = (motion["trunk"] + config.imu_bias_rad * rng.normal()
                     + config.imu_noise_rad * rng.normal(size=len(t)))
    cols.update(interaction_torques(t, motion, stride_time, controller, rng, config))
    cols.update(foot_loads(t, motion, events, mass_kg, rng, config))
    return cols

"""The command-response goals: what each override should at least do on unseen subjects."""

from __future__ import annotations

# name: (sweep, key in the sweep's result, comparison, target).
GOALS = {
    "step_length_hip_rom_change_deg": ("step_length", "hip_rom_change_deg", ">=", 10.0),
    "step_length_tracking_slope": ("step_length", "tracking_slope", ">=", 0.8),
    "step_length_tracking_max_error_m": ("step_length", "tracking_max_error", "<=", 0.03),
    "step_clearance_foot_lift_change_m": ("step_clearance", "implied_foot_lift_change_m", ">=",
                                          0.06),
    "step_clearance_knee_rom_change_deg": ("step_clearance", "knee_rom_change_deg", ">=", 10.0),
    "step_velocity_hip_rms_velocity_change_rad_s": ("step_velocity",
                                                    "hip_rms_velocity_change_rad_s", ">", 0.0),
    "step_velocity_knee_rms_velocity_change_rad_s": ("step_velocity",
                                                     "knee_rms_velocity_change_rad_s", ">", 0.0),
}


def goals(result: dict) -> dict:
    """``{name: {value, target, met}}`` for the sweeps in a command-response ``result``."""
    out = {}
    for name, (kind, key, op, target) in GOALS.items():
        if kind not in result:
            continue
        value = result[kind].get(key, float("nan"))
        met = {">=": value >= target, "<=": value <= target, ">": value > target}[op]
        out[name] = {"value": value, "target": f"{op} {target:g}", "met": bool(met)}
    return out

"""Generated level walking against real recorded gait, over the gait cycle.

The reference is the LocoMuJoCo treadmill walk in ``shared/data`` (hip and knee flexion
positive). Its ``time`` column is stretched five-fold: the pelvis moves 1.348 m in the file's
"5 s" while its own velocity column says 1.35 m/s, and every angle's derivative column is
5.0 x the numerical derivative along ``time``; the samples are 500 Hz, one second, just under
one stride. :func:`load_reference` recovers the true time base from the file itself
(position change over integrated velocity) and builds one gait cycle per leg, with heel
strike at the most forward ankle position (forward kinematics with the X2 segment lengths).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jexo.data.kinematics import ankle_position
from jexo.data.log import Trial, validate_sidecar
from jexo.data.pipeline import process_trial
from jexo.data.synthetic.generate import TrialSpec, generate_trial
from jexo.data.synthetic.intent import intended_gait
from jexo.data.synthetic.terrain import LEVEL, Segment, ramp, stairs

CYCLE_POINTS = 101


def time_scale(columns: dict[str, np.ndarray]) -> float:
    """True seconds per unit of the file's ``time`` column (from pelvis position vs velocity)."""
    t = columns["time"]
    moved = columns["pelvis_tx"][-1] - columns["pelvis_tx"][0]
    integrated = np.trapezoid(columns["dpelvis_tx"], t)
    return float(moved / integrated)


def load_reference(path: str | Path) -> dict:
    """Real gait cycles: ``{"phase": (101,), "hip_l", "knee_l", ...: (101,) rad, ...}``.

    Phase 0 is the leg's heel strike; the ~5 % of the cycle the recording does not cover is
    NaN. The left heel strike is the most forward left ankle (forward kinematics); the
    right one follows half a stride from it (:func:`half_stride_shift`). Also returns the
    stride time [s]; double support is not observable (no foot contact in the file).
    """
    raw = np.genfromtxt(path, delimiter=",", names=True)
    cols = {n: np.asarray(raw[n], dtype=np.float64) for n in raw.dtype.names}
    t = cols["time"] * time_scale(cols)
    x, _ = ankle_position(cols["hip_flexion_l"], cols["knee_angle_l"], -cols["pelvis_tilt"])
    strike_l = t[int(np.argmax(x))]
    stride = 2.0 * half_stride_shift(t, cols["knee_angle_l"], cols["knee_angle_r"])
    strikes = {"l": strike_l, "r": strike_l - 0.5 * stride}
    out = {"phase": np.linspace(0, 100, CYCLE_POINTS), "stride_time_s": stride,
           "speed_m_s": float(np.mean(cols["dpelvis_tx"])), "time_scale": time_scale(cols)}
    for side in ("l", "r"):
        phase = ((t - strikes[side]) / stride) % 1.0 * 100.0
        order = np.argsort(phase)
        covered = _covered(phase[order], out["phase"])
        for joint, name in (("hip", f"hip_flexion_{side}"), ("knee", f"knee_angle_{side}")):
            curve = np.interp(out["phase"], phase[order], cols[name][order])
            out[f"{joint}_{side}"] = np.where(covered, curve, np.nan)
    return out


def half_stride_shift(t, left, right, lo_s: float = 0.35, hi_s: float = 0.75) -> float:
    """The delay [s] that best maps the right knee onto the left one (half a stride).

    The recording starts just after a right heel strike, so the right leg's own strike is
    not observable; both legs walk the same cycle half a stride apart.
    """
    dt = float(np.median(np.diff(t)))
    best, best_r = lo_s, -2.0
    for lag in range(int(lo_s / dt), int(hi_s / dt)):
        r = np.corrcoef(left[lag:], right[:len(right) - lag])[0, 1]
        if r > best_r:
            best, best_r = lag * dt, r
    return best


def _covered(samples: np.ndarray, grid: np.ndarray, max_gap: float = 1.0) -> np.ndarray:
    """Grid points within ``max_gap`` (phase %) of a recorded sample."""
    i = np.clip(np.searchsorted(samples, grid), 1, len(samples) - 1)
    near = np.minimum(np.abs(samples[i] - grid), np.abs(samples[i - 1] - grid))
    return near <= max_gap


def cycle_average(time: np.ndarray, signal: np.ndarray, strikes: np.ndarray) -> np.ndarray:
    """Mean of ``signal`` over the strides between consecutive ``strikes``, at 101 phases."""
    curves = []
    for a, b in zip(strikes[:-1], strikes[1:], strict=True):
        curves.append(np.interp(a + (b - a) * np.linspace(0, 1, CYCLE_POINTS), time, signal))
    return np.mean(curves, axis=0)


def compare_curves(generated: np.ndarray, real: np.ndarray) -> dict[str, float]:
    """Pearson r and range of motion ratio (generated / real) where the real curve exists."""
    ok = np.isfinite(real)
    g, r = generated[ok], real[ok]
    return {"r": float(np.corrcoef(g, r)[0, 1]), "rom_generated_deg": float(np.degrees(np.ptp(g))),
            "rom_real_deg": float(np.degrees(np.ptp(r))), "rom_ratio": float(np.ptp(g) / np.ptp(r))}


# Published ranges this generator is held to (degrees, range of motion over the cycle).
# Stairs: Protopapadaki et al. 2007 (18 cm riser, 28.5 cm tread: hip ROM 28 deg larger in
# ascent than descent, knee ~3 deg larger) and Riener et al. 2002 (knee ~85-95 deg in both,
# hip ~60 deg ascending, ~30-40 deg descending). Level walking: double support 18-26 % of
# the stride, toe-off at 58-64 % (Perry & Burnfield 2010).
PUBLISHED_ROM_DEG = {
    "stairs_up": {"hip": (50.0, 75.0), "knee": (80.0, 105.0)},
    "stairs_down": {"hip": (25.0, 50.0), "knee": (75.0, 105.0)},
}
DOUBLE_SUPPORT_PCT = (18.0, 26.0)
TOE_OFF_PCT = (58.0, 64.0)


def generated_cycles(subjects, segments, seed: int, controller: str = "transparent") -> dict:
    """Cycle-averaged hip and knee of generated logs, through the data pipeline.

    Each subject walks ``segments``; the log (noise, jitter, foot plates) goes through
    :func:`jexo.data.pipeline.process_trial`, and the cycles are cut at the heel strikes it
    detects from the foot plates, as for a real log. Returns curves per joint and side
    (mean over subjects), the stride time, toe-off, contralateral heel strike and double
    support as percentages of the stride.
    """
    curves = {f"{j}_{s}": [] for j in ("hip", "knee") for s in "lr"}
    strides, toe_off, contra, double = [], [], [], []
    spec = TrialSpec("realism", segments[0].terrain.condition, tuple(segments))
    for k, subject in enumerate(subjects):
        cols, meta, _ = generate_trial(subject, spec, controller, np.random.default_rng([seed, k]))
        meta = validate_sidecar({"format_version": 1, **meta}, "generated", "realism")
        trial = process_trial(Trial(columns=cols, meta=meta))
        t = cols["time"]
        for side, other in (("l", "r"), ("r", "l")):
            hs = trial.heel_strikes[side]
            hs = hs[(hs > 3.0) & (hs < t[-1] - 1.0)]
            for joint in ("hip", "knee"):
                curves[f"{joint}_{side}"].append(cycle_average(t, cols[f"{joint}_{side}"], hs))
            period = np.diff(hs)
            strides.extend(period)
            load = _contact(cols[f"fsr_{side}"])
            load_other = _contact(cols[f"fsr_{other}"])
            for a, b in zip(hs[:-1], hs[1:], strict=True):
                inside = (t >= a) & (t < b)
                share = (t[inside] - a) / (b - a)
                toe_off.append(100 * share[np.argmax(~load[inside])])
                double.append(100 * np.mean(load[inside] & load_other[inside]))
                other_hs = trial.heel_strikes[other]
                mid = other_hs[(other_hs > a) & (other_hs < b)]
                contra.extend(100 * (mid - a) / (b - a))
    out = {name: np.mean(v, axis=0) for name, v in curves.items()}
    out.update(stride_time_s=float(np.median(strides)), toe_off_pct=float(np.median(toe_off)),
               contralateral_strike_pct=float(np.median(contra)),
               double_support_pct=float(np.median(double)))
    return out


def _contact(load: np.ndarray, fraction: float = 0.02) -> np.ndarray:
    """Foot on the plate: load above a small fraction of the trial's range."""
    lo, hi = np.percentile(load, [2, 98])
    return load > lo + fraction * (hi - lo)


def level_report(reference_path, subjects, seed: int, speed_m_s: float = 1.35,
                 duration_s: float = 25.0) -> dict:
    """Generated level walking at ``speed_m_s`` against the real recording: the figures."""
    real = load_reference(reference_path)
    gen = generated_cycles(subjects, [Segment(duration_s, LEVEL, speed_m_s)], seed)
    report = {"real_stride_time_s": real["stride_time_s"], "real_speed_m_s": real["speed_m_s"],
              **{k: gen[k] for k in ("stride_time_s", "toe_off_pct",
                                     "contralateral_strike_pct", "double_support_pct")}}
    for joint in ("hip", "knee"):
        # The generated cohort mean of both legs against the real mean of both legs, and
        # against each real leg on its own.
        curve = 0.5 * (gen[f"{joint}_l"] + gen[f"{joint}_r"])
        report[joint] = compare_curves(curve, 0.5 * (real[f"{joint}_l"] + real[f"{joint}_r"]))
        for side in "lr":
            report[f"{joint}_{side}"] = compare_curves(curve, real[f"{joint}_{side}"])
    report["curves"] = {"phase": real["phase"], "real": real, "generated": gen}
    return report


def terrain_rom(subjects, seed: int) -> dict:
    """Hip and knee on stairs and ramps [deg], cohort medians: range of motion, the angles at
    heel strike (``*_contact``), the knee's loading-response peak (``knee_loading``) and its
    overall peak (``knee_peak``), and the stance share [% of the stride]."""
    cases = {"level": Segment(20.0, LEVEL, 1.0),
             "stairs_up": Segment(12.0, stairs(0.18), 0.5),
             "stairs_down": Segment(12.0, stairs(-0.18), 0.55),
             "ramp_up_10deg": Segment(20.0, ramp(10.0), 1.0),
             "ramp_down_10deg": Segment(20.0, ramp(-10.0), 1.0)}
    out = {}
    for name, segment in cases.items():
        roms = {"hip": [], "knee": [], "knee_loading": [], "hip_contact": [],
                "knee_contact": [], "knee_peak": [], "stance": []}
        for k, subject in enumerate(subjects):
            g = intended_gait(subject, [segment], 200.0, seed + k)
            hs = g["heel_strikes"]["l"]
            hs = hs[(hs > 2.0) & (hs < segment.duration_s - 1.0)]
            to = g["toe_offs"]["l"]
            roms["stance"].append(100 * np.median([(to[(to > a) & (to < b)][0] - a) / (b - a)
                                                   for a, b in zip(hs[:-1], hs[1:], strict=True)
                                                   if np.any((to > a) & (to < b))]))
            for joint in ("hip", "knee"):
                curve = cycle_average(g["time"], g[f"{joint}_l"], hs)
                roms[joint].append(np.degrees(np.ptp(curve)))
                roms[f"{joint}_contact"].append(np.degrees(curve[0]))
                if joint == "knee":
                    roms["knee_loading"].append(np.degrees(curve[:25].max()))
                    roms["knee_peak"].append(np.degrees(curve.max()))
        out[name] = {k: float(np.median(v)) for k, v in roms.items()}
    return out

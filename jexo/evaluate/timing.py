"""Timing of the exo's reference against the wearer's own motion (pure numpy, float64).

The reference leads or lags the wearer by ``lag``: ``reference(t) ~ wearer(t - lag)``, so a
positive lag is a reference *behind* its wearer (it pulls back: resistive). Per joint, the
lag is the shift that maximises the normalised cross-correlation of the two mean-removed
trajectories, searched over whole samples within +-``max_lag_fraction`` of the gait cycle
and refined between samples by a parabola through the peak and its neighbours. Signals may
come in several contiguous runs (rows of one run are uniformly spaced in time); the
correlation pools every run's overlapping products, so a run boundary is never bridged.

In % of the gait cycle: ``100 lag / cycle_s`` with the cycle from the wearer's own phase
(:func:`cycle_from_phase`: the median interval between its wraps).

Also here, the parts of a breakdown that need no model: :func:`phase_offset` (a phase
estimate against the true phase, the circular mean of their difference in % of the cycle)
and :func:`hold_delay_s` (what sampling, a step interval and a hold add on average).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

MAX_LAG_FRACTION = 0.4  # of the cycle: beyond that a periodic signal's lag is ambiguous


@dataclass(frozen=True)
class Lag:
    """One joint's timing: ``lag_s`` > 0 means the reference runs behind the wearer."""

    lag_s: float
    lag_pct: float  # % of the gait cycle (NaN without a cycle)
    correlation: float  # peak normalised cross-correlation, in [-1, 1]
    cycle_s: float

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


def _runs(n: int, run) -> list[np.ndarray]:
    if run is None:
        return [np.arange(n)]
    run = np.asarray(run)
    if run.shape != (n,):
        raise ValueError(f"run must have one label per row ({n}), got shape {run.shape}")
    edges = np.flatnonzero(np.diff(run) != 0) + 1
    return [r for r in np.split(np.arange(n), edges) if len(r) > 1]


def cross_correlation(reference, actual, max_shift: int, run=None) -> np.ndarray:
    """Normalised cross-correlation c[k] of ``reference(t)`` with ``actual(t - k)`` for
    k = -max_shift..max_shift samples (1-D signals, pooled over runs; see module docstring)."""
    ref = np.asarray(reference, np.float64)
    act = np.asarray(actual, np.float64)
    if ref.shape != act.shape or ref.ndim != 1:
        raise ValueError(f"reference and actual must be 1-D of one length, got {ref.shape} "
                         f"and {act.shape}")
    rows = _runs(len(ref), run)
    num = np.zeros(2 * max_shift + 1)
    e_ref = np.zeros_like(num)
    e_act = np.zeros_like(num)
    for rows_ in rows:
        r = ref[rows_] - ref[rows_].mean()
        a = act[rows_] - act[rows_].mean()
        n = len(r)
        for i, k in enumerate(range(-max_shift, max_shift + 1)):
            if abs(k) >= n - 1:
                continue
            rr, aa = (r[k:], a[:n - k]) if k >= 0 else (r[:n + k], a[-k:])
            num[i] += rr @ aa
            e_ref[i] += rr @ rr
            e_act[i] += aa @ aa
    with np.errstate(invalid="ignore", divide="ignore"):
        return num / np.sqrt(e_ref * e_act)


def signal_lag(reference, actual, dt_s: float, cycle_s: float, run=None,
               max_lag_fraction: float = MAX_LAG_FRACTION) -> Lag:
    """The lag of one reference trajectory behind the wearer's (module docstring).

    Args:
        reference, actual: (T,) trajectories sampled every ``dt_s`` seconds.
        cycle_s: the gait cycle [s] (sets the search range and the % of the cycle).
        run: (T,) labels of contiguous runs (None: one run).
    """
    if not dt_s > 0 or not np.isfinite(cycle_s) or cycle_s <= 0:
        raise ValueError(f"need dt_s > 0 and a finite cycle_s > 0, got {dt_s}, {cycle_s}")
    max_shift = max(1, int(max_lag_fraction * cycle_s / dt_s))
    c = cross_correlation(reference, actual, max_shift, run)
    if not np.any(np.isfinite(c)):
        return Lag(float("nan"), float("nan"), float("nan"), float(cycle_s))
    i = int(np.nanargmax(c))
    shift = float(i - max_shift)
    if 0 < i < len(c) - 1 and np.all(np.isfinite(c[i - 1:i + 2])):
        lo, mid, hi = c[i - 1], c[i], c[i + 1]
        curvature = lo - 2.0 * mid + hi
        if curvature < 0:
            shift += 0.5 * (lo - hi) / curvature
    lag_s = shift * dt_s
    return Lag(lag_s, 100.0 * lag_s / cycle_s, float(c[i]), float(cycle_s))


def joint_lags(reference, actual, dt_s: float, cycle_s: float, names, run=None,
               max_lag_fraction: float = MAX_LAG_FRACTION) -> dict[str, dict[str, float]]:
    """:func:`signal_lag` per column of (T, J) ``reference`` / ``actual``, keyed by name."""
    reference = np.asarray(reference, np.float64)
    actual = np.asarray(actual, np.float64)
    return {name: signal_lag(reference[:, j], actual[:, j], dt_s, cycle_s, run,
                             max_lag_fraction).as_dict()
            for j, name in enumerate(names)}


def cycle_from_phase(time, phase) -> float:
    """The gait cycle [s]: the median interval between wraps of a phase [%] (T,) or (T, L)."""
    time = np.asarray(time, np.float64)
    phase = np.asarray(phase, np.float64)
    phase = phase[:, None] if phase.ndim == 1 else phase
    intervals = []
    for leg in range(phase.shape[1]):
        wraps = np.flatnonzero(np.diff(phase[:, leg]) < -50.0)
        intervals.extend(np.diff(time[wraps]))
    intervals = [i for i in intervals if i > 0]
    return float(np.median(intervals)) if intervals else float("nan")


def phase_offset(estimated_pct, true_pct) -> float:
    """Circular mean of ``estimated - true`` phase [% of the cycle], in (-50, 50].

    Negative: the estimate is behind the true phase (a lagging estimate).
    """
    d = 2.0 * np.pi * (np.asarray(estimated_pct, np.float64)
                       - np.asarray(true_pct, np.float64)) / 100.0
    d = d[np.isfinite(d)]
    if d.size == 0:
        return float("nan")
    return float(100.0 * np.angle(np.mean(np.exp(1j * d))) / (2.0 * np.pi))


def phase_from_cos_sin(cos, sin) -> np.ndarray:
    """Gait phase [0, 100) % from its (cos, sin) pair."""
    return np.mod(100.0 * np.arctan2(sin, cos) / (2.0 * np.pi), 100.0)


def closed_loop_lags(time, theta_d, q, q_own, q_intent, phase, settle_s: float = 0.0,
                     joints=("hip_l", "hip_r", "knee_l", "knee_r")) -> dict[str, float]:
    """Flat per-kind (hip, knee; mean of the legs) timing of one closed loop's trace.

    ``lag_<kind>_ms`` / ``_pct``: the reference ``theta_d`` against the joints' motion ``q``
    (what the exo pulls toward vs where the leg is); ``lag_own_<kind>_ms``: against the
    wearer's own gait ``q_own`` (the motion they would walk alone); ``lag_walked_<kind>_ms``:
    ``q`` against ``q_own`` (how far the exo and the adaptation delay the leg);
    ``lag_intent_<kind>_ms``: the adapted intent against the own gait (the wearer's
    adaptation's share). Rows before ``settle_s`` are left out; the cycle is the own phase's.
    """
    time = np.asarray(time, np.float64)
    keep = time >= settle_s
    time = time[keep]
    if keep.sum() < 10:
        return {}
    dt = float(np.median(np.diff(time)))
    cycle = cycle_from_phase(time, np.asarray(phase)[keep])
    out = {"cycle_s": cycle}
    if not np.isfinite(cycle):
        return out
    pairs = {"": (theta_d, q), "own_": (theta_d, q_own), "walked_": (q, q_own),
             "intent_": (q_intent, q_own)}
    for prefix, (ref, act) in pairs.items():
        lags = joint_lags(np.asarray(ref)[keep], np.asarray(act)[keep], dt, cycle, joints)
        for kind in ("hip", "knee"):
            values = [v for j, v in lags.items() if j.startswith(kind)]
            out[f"lag_{prefix}{kind}_ms"] = float(np.mean([v["lag_s"] for v in values]) * 1e3)
            out[f"lag_{prefix}{kind}_pct"] = float(np.mean([v["lag_pct"] for v in values]))
    return out


LAG_PAIRS = {"lag": "reference vs joints", "lag_own": "reference vs own gait",
             "lag_walked": "joints vs own gait", "lag_intent": "adapted intent vs own gait"}


def summarize_closed_loop_lags(rows: list[dict]) -> dict:
    """Per speed, each :func:`closed_loop_lags` column of sweep rows as ``{median, p10, p90,
    n}`` over the rows that hold it (NaN / None left out)."""
    out = {}
    for speed in sorted({r["speed"] for r in rows}):
        group = [r for r in rows if r["speed"] == speed]
        entry = {}
        for pair in LAG_PAIRS:
            for kind in ("hip", "knee"):
                for unit in ("ms", "pct"):
                    key = f"{pair}_{kind}_{unit}"
                    values = np.array([np.nan if r.get(key) is None else r[key]
                                       for r in group], np.float64)
                    values = values[np.isfinite(values)]
                    if values.size:
                        entry[key] = {"median": float(np.median(values)),
                                      "p10": float(np.percentile(values, 10)),
                                      "p90": float(np.percentile(values, 90)),
                                      "n": int(values.size)}
        out[f"{speed:g}"] = entry
    return out


def closed_loop_lag_markdown(summary: dict) -> list[str]:
    """:func:`summarize_closed_loop_lags` as a markdown table (median [p10, p90] ms, and %)."""
    lines = ["", "Closed-loop timing (median over conditions [10-90 %]; > 0: behind)", "",
             "| speed [m/s] | pair | hip ms | knee ms | hip % | knee % |",
             "|---|---|---|---|---|---|"]
    for speed, entry in summary.items():
        for pair, label in LAG_PAIRS.items():
            cells = []
            for kind, unit in (("hip", "ms"), ("knee", "ms"), ("hip", "pct"), ("knee", "pct")):
                v = entry.get(f"{pair}_{kind}_{unit}")
                if v is None:
                    cells.append("-")
                elif unit == "ms":
                    cells.append(f"{v['median']:+.0f} [{v['p10']:+.0f}, {v['p90']:+.0f}]")
                else:
                    cells.append(f"{v['median']:+.1f}")
            lines.append(f"| {speed} | {label} | " + " | ".join(cells) + " |")
    return lines

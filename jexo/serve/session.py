"""What the UDP loop and the therapist's page share: the therapist's target, the latest output.

The page's thread sets the therapist's *target* (:class:`jexo.serve.ramp.Target`), checked
against the physical ranges the page shows (:data:`jexo.names.COMMAND_RANGES`,
:data:`jexo.names.PHASE_ADVANCE_RANGE`); the UDP loop ramps the applied command toward it
(:mod:`jexo.serve.ramp`). Every change is logged (logger ``jexo.serve``), kept with its
timestamp in :attr:`Session.changes` (the last 1000, for the page) and handed to the
listeners (the session recorder writes all of them to disk).

Dead-man: when the last page disconnects, ``on_disconnect`` says what happens: ``"hold"``
keeps the target (the applied command stays where it is), ``"release"`` sets every feature
back to self-selected, which the ramp reaches smoothly. Neither jumps.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime
from typing import NamedTuple

import numpy as np

from jexo import names
from jexo.errors import ConfigError
from jexo.propagate.command import CommandArrays
from jexo.serve.ramp import Target

logger = logging.getLogger("jexo.serve")

# Features the therapist can override from the page (the phase is steered by the advance).
OVERRIDABLE = tuple(f for f in names.FEATURES if not f.startswith("phase_"))
ON_DISCONNECT = ("hold", "release")
CLINICAL_SCALE = 100.0  # m -> cm, m/s -> cm/s (the page's units)


class Published(NamedTuple):
    """The latest reply the loop sent, as the page reads it (cheap to build: a tuple)."""

    status: str
    seq: int
    step_index: int
    sample_time_s: float
    latency_s: float
    outputs: list  # 40 numbers: theta_d, dtheta_d, K, D (4 each), mu_f, sigma_f (12 each)
    applied: CommandArrays  # the command the controller got (after the ramp)


def check_override(feature: str, value) -> float:
    """``value`` as a float if it lies in the range the page shows, else ConfigError."""
    if feature not in OVERRIDABLE:
        raise ConfigError(f"feature must be one of {', '.join(OVERRIDABLE)}, got {feature!r}")
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"value of {feature} must be a finite number in SI units "
                          f"({names.FEATURE_UNITS[feature.rsplit('_', 1)[0]]}), got {value!r}")
    kind = feature.rsplit("_", 1)[0]
    low, high = names.COMMAND_RANGES[kind]
    unit = names.FEATURE_UNITS[kind]
    if not low <= value <= high:
        clinical = "cm/s" if unit == "m/s" else "cm"
        raise ConfigError(
            f"{feature} = {value:g} {unit} is outside its range [{low:g}, {high:g}] {unit} "
            f"({low * CLINICAL_SCALE:g} to {high * CLINICAL_SCALE:g} {clinical}, the page's "
            f"slider); values are in SI units")
    return float(value)


def check_phase_advance(delta) -> float:
    low, high = names.PHASE_ADVANCE_RANGE
    if isinstance(delta, bool) or not isinstance(delta, int | float) or not math.isfinite(delta):
        raise ConfigError(f"delta must be a finite number (% of the gait cycle), got {delta!r}")
    if not low <= delta <= high:
        raise ConfigError(f"phase advance {delta:g} % is outside its range [{low:g}, {high:g}] "
                          f"% of the gait cycle")
    return float(delta)


class Session:
    """Thread-safe holder of the therapist's target, its change log and the latest output."""

    def __init__(self, on_disconnect: str = "hold", max_changes: int = 1000):
        if on_disconnect not in ON_DISCONNECT:
            raise ConfigError(f"on_disconnect must be one of {ON_DISCONNECT}, "
                              f"got {on_disconnect!r}")
        self.on_disconnect = on_disconnect
        self._lock = threading.Lock()
        self._target = Target()
        self._overrides: dict[str, float] = {}
        self._phase_advance = 0.0
        self._max_changes = max_changes
        self.changes: list[dict] = []
        self.listeners: list[Callable[[dict], None]] = []
        self._latest: Published | None = None
        self._pages = 0

    # --- the therapist's side --------------------------------------------------------------
    @property
    def target(self) -> Target:
        """The therapist's current target (replaced, never mutated: safe to read unlocked)."""
        return self._target

    @property
    def command(self) -> dict:
        """The target as ``{"overrides": {name: SI value}, "phase_advance": %}``."""
        with self._lock:
            return {"overrides": dict(self._overrides), "phase_advance": self._phase_advance}

    def set_override(self, feature: str, value: float | None) -> dict:
        """Override ``feature``'s mean with ``value`` (SI), or release it (``None``).

        Raises ConfigError naming the range for an unknown feature or out-of-range value.
        """
        if value is None:
            if feature not in OVERRIDABLE:
                check_override(feature, 0.0)  # the unknown-feature message
        else:
            value = check_override(feature, value)

        def edit(overrides: dict, advance: float):
            overrides = {k: v for k, v in overrides.items() if k != feature}
            if value is not None:
                overrides[feature] = value
            return overrides, advance

        return self._change("override", {"feature": feature, "value": value}, edit)

    def set_phase_advance(self, delta: float) -> dict:
        """Set the gait-phase advance (% of the cycle); ConfigError outside its range."""
        delta = check_phase_advance(delta)
        return self._change("phase_advance", {"delta": delta},
                            lambda overrides, advance: (overrides, delta))

    def reset(self, reason: str = "therapist") -> dict:
        """All back to self-selected (no overrides, no advance); the ramp gets there smoothly."""
        return self._change("reset", {"by": reason}, lambda overrides, advance: ({}, 0.0))

    def _change(self, action: str, detail: dict, edit) -> dict:
        with self._lock:
            overrides, advance = edit(self._overrides, self._phase_advance)
            mask, values = np.zeros(len(names.FEATURES), bool), np.zeros(len(names.FEATURES))
            for feature, value in overrides.items():
                i = names.FEATURES.index(feature)
                mask[i], values[i] = True, value
            self._overrides, self._phase_advance = overrides, advance
            self._target = Target(mask, values, advance)
            command = {"overrides": dict(overrides), "phase_advance": advance}
            entry = _entry(action, {**detail, "command": command})
            self.changes.append(entry)
            del self.changes[:-self._max_changes]
        logger.info("therapist %s %s -> overrides=%s phase_advance=%s", action, detail,
                    overrides, advance)
        self._notify(entry)
        return command

    def event(self, action: str, **detail) -> dict:
        """Log a non-command event (page connected/lost) like a change."""
        entry = _entry(action, detail)
        with self._lock:
            self.changes.append(entry)
            del self.changes[:-self._max_changes]
        logger.info("session %s %s", action, detail)
        self._notify(entry)
        return entry

    def _notify(self, entry: dict) -> None:
        for listener in list(self.listeners):
            listener(entry)

    # --- the page's connection (dead-man) ----------------------------------------------------
    def page_connected(self) -> None:
        with self._lock:
            self._pages += 1
            pages = self._pages
        self.event("page_connected", pages=pages)

    def page_disconnected(self) -> None:
        with self._lock:
            self._pages = max(0, self._pages - 1)
            pages = self._pages
        self.event("page_disconnected", pages=pages, policy=self.on_disconnect)
        if pages == 0 and self.on_disconnect == "release":
            with self._lock:
                active = bool(self._overrides) or self._phase_advance != 0.0
            if active:
                self.reset(reason="page_disconnected")

    @property
    def pages(self) -> int:
        return self._pages

    # --- the loop's side ------------------------------------------------------------------
    def publish(self, published: Published) -> None:
        """Record the reply just sent to the exoskeleton (read by the page's stream)."""
        self._latest = published  # one reference assignment: atomic, no lock on the hot path

    def live_state(self) -> dict:
        """The latest reference, gait phase, target and applied command (page stream)."""
        latest = self._latest
        state = {"server_time_unix_s": time.time(), "command": self.command,
                 "features": list(names.FEATURES), "joints": list(names.JOINTS)}
        if latest is None:
            return {**state, "status": "no_data"}
        j, f = len(names.JOINTS), len(names.FEATURES)
        out = latest.outputs
        mu_f = out[4 * j:4 * j + f]
        mask, values = np.asarray(latest.applied.mask), np.asarray(latest.applied.values)
        applied = {name: float(values[i]) for i, name in enumerate(names.FEATURES) if mask[i]}
        return {**state, "status": latest.status, "seq": latest.seq,
                "step_index": latest.step_index, "sample_time_s": _finite(latest.sample_time_s),
                "step_latency_ms": latest.latency_s * 1e3,
                "applied": {"overrides": applied,
                            "phase_advance": float(latest.applied.phase_advance)},
                "theta_d": _finite_list(out[:j]), "dtheta_d": _finite_list(out[j:2 * j]),
                "K": _finite_list(out[2 * j:3 * j]), "D": _finite_list(out[3 * j:4 * j]),
                "mu_f": _finite_list(mu_f), "sigma_f": _finite_list(out[4 * j + f:]),
                "gait_phase_pct": {side: gait_phase_pct(mu_f, side) for side in names.SIDES}}


def _entry(action: str, detail: dict) -> dict:
    now = time.time()
    return {"time_unix_s": now,
            "time_utc": datetime.fromtimestamp(now, UTC).isoformat(timespec="milliseconds"),
            "action": action, **detail}


def gait_phase_pct(mu_f, side: str) -> float | None:
    """The gait phase in [0, 100) % from a leg's (cos, sin) feature means."""
    c = float(mu_f[names.FEATURES.index(f"phase_cos_{side}")])
    s = float(mu_f[names.FEATURES.index(f"phase_sin_{side}")])
    if not (math.isfinite(c) and math.isfinite(s)):
        return None
    return (math.degrees(math.atan2(s, c)) / 3.6) % 100.0


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None  # JSON has no NaN


def _finite_list(xs) -> list[float | None]:
    return [_finite(float(x)) for x in xs]

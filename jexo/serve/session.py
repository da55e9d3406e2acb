"""What the UDP loop and the therapist's page share: the command and the latest reference.

The page's thread writes the therapist's command; the UDP loop reads it before every step,
so a change takes effect on the next sensor sample. Every change is logged (Python logging,
logger ``jexo.serve``) and kept with its timestamp in :attr:`Session.changes`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime

from jexo import names
from jexo.propagate.command import Command, CommandArrays
from jexo.serve.protocol import ReferenceMessage

logger = logging.getLogger("jexo.serve")

# Features the therapist can override from the page (the phase is steered by the advance).
OVERRIDABLE = tuple(f for f in names.FEATURES if not f.startswith("phase_"))


class Session:
    """Thread-safe holder of the therapist's command, its change log and the latest output."""

    def __init__(self, max_changes: int = 1000):
        self._lock = threading.Lock()
        self._edit_lock = threading.Lock()
        self._command = Command()
        self._arrays = self._command.arrays()
        self._max_changes = max_changes
        self.changes: list[dict] = []
        self._latest: ReferenceMessage | None = None
        self._latest_sample_time_s = math.nan

    # --- the therapist's side --------------------------------------------------------------
    @property
    def command(self) -> Command:
        with self._lock:
            return self._command

    @property
    def command_arrays(self) -> CommandArrays:
        """The current command in the form the controller takes (built once per change)."""
        with self._lock:
            return self._arrays

    def set_override(self, feature: str, value: float | None) -> Command:
        """Override ``feature``'s mean with ``value`` (SI units), or release it (``None``).

        Raises ConfigError (from :class:`Command`) for an unknown name or implausible value.
        """
        def edit(old: Command) -> Command:
            overrides = {k: v for k, v in old.overrides.items() if k != feature}
            if value is not None:
                overrides[feature] = float(value)
            return Command(overrides, old.phase_advance)

        return self._change("override", {"feature": feature, "value": value}, edit)

    def set_phase_advance(self, delta: float) -> Command:
        """Set the gait-phase advance delta (% of the cycle); raises ConfigError if not finite."""
        return self._change("phase_advance", {"delta": delta},
                            lambda old: Command(old.overrides, delta))

    def reset(self) -> Command:
        """Back to the self-selected gait: no overrides, no phase advance."""
        return self._change("reset", {}, lambda old: Command())

    def _change(self, action: str, detail: dict, edit: Callable[[Command], Command]) -> Command:
        with self._edit_lock:  # one edit at a time: read, build, swap
            command = edit(self.command)
            arrays = command.arrays()
            now = time.time()
            entry = {"time_unix_s": now,
                     "time_utc": datetime.fromtimestamp(now, UTC).isoformat(
                         timespec="milliseconds"),
                     "action": action, **detail, "command": command_as_dict(command)}
            with self._lock:
                self._command, self._arrays = command, arrays
                self.changes.append(entry)
                del self.changes[:-self._max_changes]
        logger.info("therapist %s %s -> overrides=%s phase_advance=%s", action, detail,
                    command.overrides, command.phase_advance)
        return command

    # --- the loop's side ------------------------------------------------------------------
    def publish(self, reference: ReferenceMessage, sample_time_s: float) -> None:
        """Record the reference just sent to the exoskeleton (read by the page's stream)."""
        with self._lock:
            self._latest, self._latest_sample_time_s = reference, sample_time_s

    def live_state(self) -> dict:
        """The latest reference, gait phase and command as a JSON-ready dict (page stream)."""
        with self._lock:
            ref, sample_time_s, command = self._latest, self._latest_sample_time_s, self._command
        state = {"server_time_unix_s": time.time(), "command": command_as_dict(command),
                 "features": list(names.FEATURES), "joints": list(names.JOINTS)}
        if ref is None:
            return {**state, "status": "no_data"}
        return {**state, "status": ref.status_name, "seq": ref.seq_answered,
                "step_index": ref.step_index, "sample_time_s": _finite(sample_time_s),
                "step_latency_ms": ref.step_latency_s * 1e3,
                "mu_f": _finite_list(ref.mu_f), "sigma_f": _finite_list(ref.sigma_f),
                "theta_d": _finite_list(ref.theta_d), "dtheta_d": _finite_list(ref.dtheta_d),
                "K": _finite_list(ref.K), "D": _finite_list(ref.D),
                "gait_phase_pct": {side: gait_phase_pct(ref.mu_f, side) for side in names.SIDES}}


def command_as_dict(command: Command) -> dict:
    return {"overrides": dict(command.overrides), "phase_advance": command.phase_advance}


def gait_phase_pct(mu_f, side: str) -> float | None:
    """The gait phase in [0, 100) % from a leg's (cos, sin) feature means."""
    c = mu_f[names.FEATURES.index(f"phase_cos_{side}")]
    s = mu_f[names.FEATURES.index(f"phase_sin_{side}")]
    if not (math.isfinite(c) and math.isfinite(s)):
        return None
    return (math.degrees(math.atan2(s, c)) / 3.6) % 100.0


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None  # JSON has no NaN


def _finite_list(xs) -> list[float | None]:
    return [_finite(x) for x in xs]

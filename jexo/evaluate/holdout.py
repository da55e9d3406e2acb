"""Test data is never calibration data: drop what a calibrated controller was fitted on.

A controller calibrated to one user (``jexo calibrate``) records in its artefact meta which
stretches of which logs it used: ``meta.calibration = {"user", "logs", "minutes", "spans":
[[log, start_s, end_s], ...], ...}``. Evaluating it on the same user's logs must leave
those stretches out, or the test would score the fit on its own training data.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from jexo.data.dataset import Dataset
from jexo.errors import JexoError
from jexo.names import SAMPLE_RATE_HZ, WINDOW_LENGTH

WINDOW_S = (WINDOW_LENGTH - 1) / SAMPLE_RATE_HZ  # first to last sample of a window


def calibration_rows(dataset: Dataset, record: dict[str, Any]) -> np.ndarray:
    """Boolean mask of the windows that see any sample of the calibration's spans.

    A span ``[log, start_s, end_s]`` matches the record's user's trials of the same file
    stem (every one of them: a dataset keeps stems, not paths, and two sessions recorded by
    ``jexo serve`` share stems, so in doubt a window is left out); a window (its last sample
    at ``time``) touches it when ``[time - WINDOW_S, time]`` overlaps ``[start_s, end_s]``.
    """
    try:
        user = str(record["user"])
        spans = [(Path(str(log)).stem, float(start), float(end))
                 for log, start, end in record["spans"]]
    except (KeyError, TypeError, ValueError) as error:
        raise JexoError(f"the artefact's calibration record is malformed ({error!r}): it "
                        "needs 'user' and 'spans' = [[log, start_s, end_s], ...]") from None
    rows = np.zeros(len(dataset), bool)
    if user not in dataset.subjects:
        return rows
    mine = dataset.subject == dataset.subjects.index(user)
    for stem, start, end in spans:
        trial = np.isin(dataset.trial, [i for i, t in enumerate(dataset.trials) if t == stem])
        rows |= mine & trial & (dataset.time >= start) & (dataset.time - WINDOW_S <= end)
    return rows


def without_calibration(dataset: Dataset, record: dict[str, Any] | None
                        ) -> tuple[Dataset, dict[str, Any] | None]:
    """``dataset`` less the calibration's windows, and what was left out (None: no record).

    Raises:
        JexoError: nothing is left to test on (every window is calibration data).
    """
    if record is None:
        return dataset, None
    drop = calibration_rows(dataset, record)
    if drop.all():
        raise JexoError(f"every one of the {len(dataset)} windows is calibration data of user "
                        f"{record['user']!r} ({record.get('minutes', '?')} min of "
                        f"{len(record['spans'])} log(s)): evaluate on logs the calibration "
                        "did not use")
    summary = {"user": str(record["user"]), "windows_excluded": int(drop.sum()),
               "logs": sorted({Path(str(s[0])).stem for s in record["spans"]}),
               "minutes": record.get("minutes")}
    return dataset.select(~drop), summary

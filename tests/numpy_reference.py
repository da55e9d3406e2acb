"""Float64 numpy forward passes of the FEM and CPM heads: the tests' independent reference.

Written from the parameter layout documented in ``jexo.models`` (gates i, f, g, o; direction
0 forward, 1 backward, concatenated per time step; ReLU dense layers; tanh outputs), with
plain loops and none of the jax code.
"""

from __future__ import annotations

import jax
import numpy as np


def float64(tree):
    """Host float64 copies of every leaf of ``tree``."""
    return jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), tree)


def _sigmoid(z):
    return 1.0 / (1.0 + np.exp(-z))


def bilstm(x, w_in, w_rec, b):
    """Textbook bidirectional LSTM, one net: x (T, I) -> (T, 2H).

    ``w_in`` (2, I, 4H), ``w_rec`` (2, H, 4H), ``b`` (2, 4H); direction 0 runs forward.
    """
    steps, hidden = x.shape[0], w_rec.shape[1]
    out = np.zeros((steps, 2 * hidden))
    for d, order in enumerate([range(steps), reversed(range(steps))]):
        h, c = np.zeros(hidden), np.zeros(hidden)
        for t in order:
            i, f, g, o = np.split(x[t] @ w_in[d] + h @ w_rec[d] + b[d], 4)
            c = _sigmoid(f) * c + _sigmoid(i) * np.tanh(g)
            h = _sigmoid(o) * np.tanh(c)
            out[t, d * hidden:(d + 1) * hidden] = h
    return out


def fem_head(params, window) -> float:
    """One FEM head on one normalised window (T, C) -> its output in [-1, 1]."""
    p = float64(params)
    h = np.asarray(window, np.float64)
    for layer in ("lstm1", "lstm2"):
        h = bilstm(h, p[layer]["w_in"], p[layer]["w_rec"], p[layer]["b"])
    h = np.maximum(h.reshape(-1) @ p["dense"]["w"] + p["dense"]["b"], 0.0)
    return float(np.tanh(h @ p["out"]["w"] + p["out"]["b"])[0])


def cpm_head(params, features):
    """One CPM head on normalised features (..., 12) -> outputs (...) in [-1, 1]."""
    p = float64(params)
    h = np.asarray(features, np.float64)
    for k in range(len(p) - 1):
        h = np.maximum(h @ p[f"dense_{k}"]["w"] + p[f"dense_{k}"]["b"], 0.0)
    return np.tanh(h @ p["out"]["w"] + p["out"]["b"])[..., 0]


def fem_ensemble(params, window) -> np.ndarray:
    """Every head of a stacked FEM ensemble (leaves (M, F, ...)) -> (M, F), one by one."""
    p = float64(params)
    members, heads = p["out"]["b"].shape[:2]
    out = np.zeros((members, heads))
    for m in range(members):
        for f in range(heads):
            out[m, f] = fem_head(jax.tree_util.tree_map(lambda a, m=m, f=f: a[m, f], p), window)
    return out

"""Prandtl-Ishlinskii hysteresis (truth side).

Play operator, eq. (7) of the hybrid-MEM paper (backlash of half-width r):
    y_k = max(u_k - r, min(u_k + r, y_{k-1})),  y_{-1} = 0 (virgin state)
PI model, eq. (6):  y = sum_j w_j H_{r_j}(u).
Sources: Krasnosel'skii & Pokrovskii, "Systems with Hysteresis" (1989); Brokate & Sprekels,
"Hysteresis and Phase Transitions" (1996); Kuhnen, Eur. J. Control 9 (2003) 407-418.
"""

import numpy as np


def play_const(u, r, y0=None):
    """Exact discrete play operators (constant thresholds r, shape (N,)) on the samples u.

    Uses that on a monotone run the recursion has a closed form: rising -> max(y_start, u - r),
    falling -> min(y_start, u + r). Returns array (len(u), N).
    """
    u = np.asarray(u, dtype=float)
    r = np.atleast_1d(np.asarray(r, dtype=float))
    n = u.size
    out = np.empty((n, r.size))
    state = np.zeros(r.size) if y0 is None else np.array(y0, dtype=float)
    state = np.maximum(u[0] - r, np.minimum(u[0] + r, state))
    out[0] = state
    if n == 1:
        return out
    d = np.sign(np.diff(u))
    # flat steps change nothing; attach them to the previous run
    nz = np.flatnonzero(d)
    if nz.size == 0:
        out[1:] = state
        return out
    idx = np.maximum.accumulate(np.where(d != 0, np.arange(d.size), -1))
    d = np.where(idx >= 0, d[np.maximum(idx, 0)], d[nz[0]])
    # run boundaries (in sample index space, runs cover samples 1..n-1)
    change = np.flatnonzero(np.diff(d)) + 1
    starts = np.concatenate(([0], change)) + 1
    ends = np.concatenate((change, [d.size])) + 1
    for a, b in zip(starts, ends):
        seg = u[a:b, None]
        if d[a - 1] > 0:
            out[a:b] = np.maximum(state, seg - r)
        else:
            out[a:b] = np.minimum(state, seg + r)
        state = out[b - 1]
    return out


def play_loop(u, R):
    """Discrete play operators with time-varying thresholds R (shape (n, N)); eq. (7) per sample."""
    u = np.asarray(u, dtype=float)
    lo = u[:, None] - R
    hi = u[:, None] + R
    out = np.empty_like(lo)
    y = np.zeros(R.shape[1])
    for k in range(u.size):
        np.minimum(hi[k], y, out=y)
        np.maximum(lo[k], y, out=y)
        out[k] = y
    return out


def pi_output(u, thresholds, weights):
    """PI model output y = sum_j w_j H_{r_j}(u) (virgin initial state)."""
    return play_const(u, thresholds) @ np.asarray(weights, dtype=float)


def loading_stroke(thresholds, weights, v):
    """Output of the initial loading curve at voltage v: sum_j w_j max(v - r_j, 0)."""
    r = np.asarray(thresholds, float)
    return float(np.sum(np.asarray(weights, float) * np.maximum(v - r, 0.0)))


def fit_weights_nnls(u, y, thresholds):
    """Least-squares PI weights on a given threshold grid (non-negative), the 'classical'
    identification of the rate-independent hysteresis."""
    from scipy.optimize import nnls

    A = play_const(u, thresholds)
    w, _ = nnls(A, y)
    return w

"""Where the residual lies: regimes of the motion, the noise floor, spectrum and cross-correlation."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.signal import correlate, welch


def noise_floor(residual: np.ndarray, dt: float, resolution: float) -> float:
    """RMS [m] of the part of a residual no model can explain: white sensor noise and quantisation.

    The lower of two estimates, so a fast effect is not taken for noise: the robust spread of first
    differences, and the spectrum's level in the top fifth of the band; never below the
    quantisation floor ``resolution / sqrt(12)``.
    """
    r = residual - np.mean(residual)
    d = np.diff(r)
    mad = 1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(2.0)
    est = [mad]
    if r.size >= 256:
        f, p = welch(r, fs=1.0 / dt, nperseg=min(2048, r.size))
        top = p[f >= 0.4 / dt]
        if top.size:
            est.append(float(np.sqrt(np.median(top) * 0.5 / dt)))
    return float(max(min(est), resolution / np.sqrt(12.0)))


def integrated_time(r: np.ndarray, max_lag: int = 2000) -> float:
    """Integrated autocorrelation time [samples] of a residual (1 for white noise)."""
    r = r - r.mean()
    n = r.size
    if n < 8 or not np.any(r):
        return 1.0
    f = np.fft.rfft(r, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[: min(n, max_lag)]
    ac = ac / ac[0]
    below = np.flatnonzero(ac < 0.05)
    cut = int(below[0]) if below.size else ac.size
    return float(max(1.0, 1.0 + 2.0 * np.sum(ac[1:cut])))


def rests(
    v: np.ndarray, rows: np.ndarray, tol: float, min_samples: int = 200
) -> list[tuple[np.ndarray, int]]:
    """Stretches where the input ``v`` [V] rests: it stays within ``tol`` [V] of one value for at
    least ``min_samples`` samples. Every play operator, at any threshold, is frozen there, so no PI
    model of any grid or weights changes its output: a residual that moves at rest is not hysteresis.

    Returned: ``(idx, came_from)`` per rest, ``idx`` its samples in ``rows`` after its first quarter
    (the fast transients of the move into it: dynamics, delay, bandwidth), ``came_from`` the sign
    of the move that led into it (+1 from below, -1 from above)."""
    v = np.asarray(v, float)
    dv = np.diff(v, prepend=v[0])
    still = np.abs(dv) <= tol
    keep = np.zeros(v.size, bool)
    keep[rows] = True
    moves = np.flatnonzero(~still)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(np.int8), [0]])))
    out = []
    for s, e in zip(edges[::2], edges[1::2], strict=True):
        if e - s < min_samples or np.ptp(v[s:e]) > tol:
            continue  # too short, or a slow move (the plays would follow it)
        before = moves[moves < s]
        if not before.size:
            continue  # a rest from the start: no move led into it
        idx = np.arange(s + (e - s) // 4, e)
        idx = idx[keep[idx]]
        if idx.size >= min_samples // 2:
            out.append((idx, int(np.sign(dv[before[-1]]))))
    return out


class AtRest:
    """The rests of a recording (``rests``) as a read-out of a trend: where every play operator is
    frozen, the rate [per s] a record moves at is the same for any PI grid or weights.

    ``slopes(z)``: the within-rest slope of ``z`` pooled over the rests reached from below and,
    apart, over those reached from above, each with its standard error (from the detrended record
    at rest, counted with its autocorrelation time: slow coloured noise is few samples).
    ``slope(z)``: the mean of the two, linear in ``z`` (of each column of a matrix); a creep moves
    the two kinds opposite ways and cancels there, a drift moves both alike. ``trend(z)``: that
    mean and its standard error. ``z`` holds the values at ``rows``, the rests' samples in order."""

    def __init__(self, t: np.ndarray, parts: list[tuple[np.ndarray, int]]):
        self.rows = np.concatenate([idx for idx, _ in parts]) if parts else np.array([], int)
        self.kinds = sorted({c for _, c in parts}, reverse=True)
        starts = np.cumsum([0] + [idx.size for idx, _ in parts])
        # per kind: its positions in ``rows``, the time centred in each rest, each rest's slice
        self._groups: dict[int, tuple[np.ndarray, np.ndarray, list[slice]]] = {}
        self.w = np.zeros(self.rows.size)  # the mean slope's weights
        self._t = np.asarray(t, float)[self.rows] if self.rows.size else np.array([])
        for c in self.kinds:
            mine = [(int(s), idx) for (idx, cc), s in zip(parts, starts, strict=False) if cc == c]
            at = np.concatenate([np.arange(s, s + idx.size) for s, idx in mine])
            tt = np.concatenate([t[idx] - t[idx].mean() for _, idx in mine])
            ends = np.cumsum([idx.size for _, idx in mine])
            segs = [slice(int(e) - idx.size, int(e)) for e, (_, idx) in zip(ends, mine, strict=True)]
            self.w[at] = tt / float(tt @ tt) / len(self.kinds)
            self._groups[c] = (at, tt, segs)

    @property
    def both(self) -> bool:
        """Rests reached from below and from above: a drift can be told from a creep."""
        return len(self.kinds) == 2

    def slope(self, z: np.ndarray) -> np.ndarray:
        """The mean within-rest rate of ``z`` (of each column)."""
        return self.w @ z

    def centred(self, z: np.ndarray) -> np.ndarray:
        """``z`` about each rest's own mean (where the loop's misfit is a constant), kind by kind."""
        return np.concatenate(
            [z[at][s] - z[at][s].mean() for at, _, segs in self._groups.values() for s in segs]
        )

    def slopes(self, z: np.ndarray) -> dict[int, tuple[float, float]]:
        """Per kind of rest (+1 reached from below, -1 from above): the pooled slope, its error."""
        out = {}
        for c, (at, tt, segs) in self._groups.items():
            zz = z[at]
            zc = np.concatenate([zz[s] - zz[s].mean() for s in segs])
            s_tt = float(tt @ tt)
            b = float(tt @ zc) / s_tt
            e = zc - b * tt
            out[c] = (b, float(np.sqrt(np.mean(e * e) * integrated_time(e) / s_tt)))
        return out

    def along(self, z: np.ndarray, g: np.ndarray) -> dict[int, tuple[float, float]]:
        """Per kind of rest: the coefficient of ``z`` on ``g`` (both about each rest's own mean) and
        its error, as ``slopes`` for a curve ``g`` in place of the time (1: ``z`` moves at rest as
        ``g`` does; for ``g`` a ramp of rate ``a`` it is the slope over ``a``)."""
        out = {}
        for c, (at, _, segs) in self._groups.items():
            zz, gg = z[at], g[at]
            zc = np.concatenate([zz[s] - zz[s].mean() for s in segs])
            gc = np.concatenate([gg[s] - gg[s].mean() for s in segs])
            s_gg = float(gc @ gc)
            if not s_gg > 0:
                out[c] = (0.0, math.inf)
                continue
            b = float(gc @ zc) / s_gg
            e = zc - b * gc
            out[c] = (b, float(np.sqrt(np.mean(e * e) * integrated_time(e) / s_gg)))
        return out

    def halves(self, z: np.ndarray) -> dict[int, tuple[tuple[float, float], tuple[float, float]]]:
        """Per kind of rest: the pooled slope of ``z`` and its error over the first half of each
        rest, and over the second half. A creep decelerates within a rest; a drift does not."""
        out = {}
        for c, (at, _, segs) in self._groups.items():
            zz = z[at]
            tt_all = self._t[at]
            parts = []
            for first in (True, False):
                zs, ts = [], []
                for s in segs:
                    n = s.stop - s.start
                    h = slice(s.start, s.start + n // 2) if first else slice(s.start + n // 2, s.stop)
                    ts.append(tt_all[h] - tt_all[h].mean())
                    zs.append(zz[h] - zz[h].mean())
                tt, zc = np.concatenate(ts), np.concatenate(zs)
                s_tt = float(tt @ tt)
                b = float(tt @ zc) / s_tt
                e = zc - b * tt
                parts.append((b, float(np.sqrt(np.mean(e * e) * integrated_time(e) / s_tt))))
            out[c] = (parts[0], parts[1])
        return out

    def trend(self, z: np.ndarray) -> tuple[float, float]:
        """The mean rate of ``z`` at rest and its standard error."""
        s = list(self.slopes(z).values())
        return float(np.mean([b for b, _ in s])), float(np.sqrt(sum(e * e for _, e in s)) / len(s))


def sweeps(u: np.ndarray, share: float = 0.5) -> tuple[int, int]:
    """The rising and falling sweeps of ``u`` that cover at least ``share`` of its range, each
    counted from one reversal to the next (a move back of less than that is no reversal).

    A drift in time can be told from the hysteresis only where the input passes the same level
    the same way at two times: with one rising sweep (one triangle) time and input go together,
    and a curve in time can copy any function along the pass."""
    u = np.asarray(u, float)
    u = u[np.isfinite(u)]
    if u.size < 2:
        return 0, 0
    h = share * float(np.ptp(u))
    if not h > 0:
        return 0, 0
    up = down = 0
    lo = hi = float(u[0])
    direction = 0  # +1 rising from lo, -1 falling from hi, 0 not yet known
    for x in u:
        if direction >= 0:
            if x > hi:
                hi = x
            if direction == 0 and x < lo:
                lo = x
            if hi - lo >= h and direction == 0:
                direction = 1 if x == hi else -1
            if direction == 1 and hi - x >= h:  # a reversal at hi: the rise from lo counted
                up += 1
                direction, lo = -1, x
                continue
        if direction == -1:
            if x < lo:
                lo = x
            if x - lo >= h:  # a reversal at lo: the fall from hi counted
                down += 1
                direction, hi = 1, x
    # the sweep under way at the end counts when it covers the share
    if direction == 1 and hi - lo >= h:
        up += 1
    elif direction == -1 and hi - lo >= h:
        down += 1
    return up, down


def regimes(t: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, list[tuple[int, int, str]]]:
    """Label each sample's regime and cut the record into segments of one regime each.

    Regimes: ``dwell`` (input at rest after a change), ``ramp up``, ``ramp down``, ``near reversal``
    (around a turning point of the input). Segment labels add ``fast``/``slow`` (mean input rate
    against the record's median when moving) and the amplitude band ``low``/``mid``/``high``.
    """
    n = u.size
    dt = float(np.median(np.diff(t)))
    k = max(1, int(round(0.005 / dt)))  # smooth the rate over about 5 ms
    rate = np.gradient(np.convolve(u, np.ones(k) / k, mode="same"), dt)
    moving_thr = 0.02 * np.percentile(np.abs(rate), 95) + 1e-12
    label = np.where(np.abs(rate) < moving_thr, 0, np.where(rate > 0, 1, 2))  # dwell, up, down
    # turning points: the sign of the rate flips between two moving stretches
    moving = np.flatnonzero(label > 0)
    near = np.zeros(n, bool)
    if moving.size > 1:
        flips = moving[1:][label[moving[1:]] != label[moving[:-1]]]
        w = max(1, int(0.03 * n / max(flips.size + 1, 1)))
        for f in flips:
            near[max(0, f - w) : f + w] = True
    label = np.where(near & (label > 0), 3, label)
    names = {0: "dwell", 1: "ramp up", 2: "ramp down", 3: "near reversal"}
    # contiguous runs, the short ones merged into their neighbour
    min_len = max(3, n // 200)
    edges = np.flatnonzero(np.diff(label)) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [n]])
    segs: list[list[int]] = []
    for s, e in zip(starts, ends, strict=True):
        if segs and (e - s < min_len or label[s] == segs[-1][2]):
            segs[-1][1] = e
        else:
            segs.append([int(s), int(e), int(label[s])])
    speed_ref = np.median(np.abs(rate[label > 0])) if np.any(label > 0) else 0.0
    lo, hi = np.min(u), np.max(u)
    span = hi - lo if hi > lo else 1.0
    out = []
    for s, e, lab in segs:
        name = names[lab]
        if lab in (1, 2, 3):
            name += ", fast" if np.mean(np.abs(rate[s:e])) > speed_ref else ", slow"
        level = (np.mean(u[s:e]) - lo) / span
        name += ", " + ("low" if level < 1 / 3 else "mid" if level < 2 / 3 else "high") + " amplitude"
        out.append((s, e, name))
    return label, out


def where(t: np.ndarray, u: np.ndarray, residual: np.ndarray, top: int = 8) -> list[dict[str, Any]]:
    """Segments ranked by their share of the squared residual."""
    _, segs = regimes(t, u)
    total = float(np.sum(residual**2)) or 1.0
    rows: list[dict[str, Any]] = []  # JSON rows, plus the private ``_slice`` the caller pops
    for s, e, name in segs:
        r = residual[s:e]
        rows.append(
            {
                "t_start": float(t[s]),
                "t_end": float(t[e - 1]),
                "rms": float(np.sqrt(np.mean(r**2))),
                "share": float(np.sum(r**2) / total),
                "regime": name,
                "_slice": (s, e),
            }
        )
    rows.sort(key=lambda d: d["share"], reverse=True)
    return rows[:top]


def by_regime(t: np.ndarray, u: np.ndarray, residual: np.ndarray) -> dict[str, dict[str, float]]:
    """Residual RMS and share per regime kind (dwell, ramp up, ...)."""
    label, _ = regimes(t, u)
    names = {0: "dwell", 1: "ramp up", 2: "ramp down", 3: "near reversal"}
    total = float(np.sum(residual**2)) or 1.0
    out: dict[str, dict[str, float]] = {}
    for k, name in names.items():
        m = label == k
        if m.any():
            out[name] = {
                "rms": float(np.sqrt(np.mean(residual[m] ** 2))),
                "share": float(np.sum(residual[m] ** 2) / total),
                "fraction_of_time": float(m.mean()),
            }
    return out


def spectrum(residual: np.ndarray, dt: float, floor_rms: float) -> dict:
    """Welch spectrum of the residual against the white noise floor's level."""
    f, p = welch(residual - residual.mean(), fs=1.0 / dt, nperseg=min(2048, residual.size))
    floor_psd = floor_rms**2 * 2.0 * dt
    i = int(np.argmax(p[1:])) + 1 if p.size > 1 else 0
    above = f[p > 10 * floor_psd]
    return {
        "f": f,
        "psd": p,
        "floor_psd": floor_psd,
        "peak_hz": float(f[i]),
        "peak_over_floor": float(p[i] / floor_psd) if floor_psd > 0 else float("inf"),
        "band_above_10x_floor_hz": [float(above.min()), float(above.max())] if above.size else None,
    }


def cross_correlation(
    residual: np.ndarray, u: np.ndarray, dt: float, max_lag_s: float = 0.5
) -> dict[str, dict[str, float]]:
    """Normalised cross-correlation of the residual with the input and with its rate."""
    rate = np.gradient(u, dt)
    out: dict[str, dict[str, float]] = {}
    n = residual.size
    L = min(int(max_lag_s / dt), n // 4)
    r = (residual - residual.mean()) / (residual.std() or 1.0)
    for name, x in (("u", u), ("rate", rate)):
        xs = (x - x.mean()) / (x.std() or 1.0)
        full = correlate(r, xs, mode="full", method="fft") / n  # lag k: r[i + k] against x[i]
        lags = np.arange(-(n - 1), n)
        keep = np.abs(lags) <= L
        c, lags = full[keep], lags[keep]
        i = int(np.argmax(np.abs(c)))
        out[name] = {"max_abs": float(abs(c[i])), "at_lag_s": float(lags[i] * dt), "value": float(c[i])}
    return out

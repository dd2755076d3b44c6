"""Command trajectories u(t) [V], sampled at fs, starting at 0 V from rest, within [0, v_max].

Kinds: triangles (several rates and amplitudes), multisine, damped sines, staircases with dwells,
raster scan lines (fast triangles on a slow offset), random band-limited, minor loops.
The command is taken as the piecewise-linear signal through its samples (a DAC followed by
its reconstruction), so the simulator interpolates it linearly onto its internal grid.
"""

import numpy as np
from scipy import signal

KINDS = ("triangles", "multisine", "damped_sine", "staircase", "raster", "random_bl", "minor_loops")


def _ramp_in(t, t1):
    """Raised-cosine 0 -> 1 over [0, t1]."""
    x = np.clip(t / t1, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * x)


def _pwl(knots_t, knots_v, t):
    return np.interp(t, knots_t, knots_v)


def triangles(t, V, rng):
    T = t[-1]
    kt, kv = [0.0], [0.0]
    lo = 0.0
    while kt[-1] < T:
        top = rng.uniform(0.35, 1.0) * V
        f = float(np.exp(rng.uniform(np.log(0.3), np.log(6.0))))
        ncyc = int(rng.integers(1, 4))
        for _ in range(ncyc):
            half = 0.5 / f
            kt.append(kt[-1] + half)
            kv.append(top)
            lo = rng.uniform(0.0, 0.25) * top
            kt.append(kt[-1] + half)
            kv.append(lo)
    return _pwl(kt, kv, t), {"note": "triangles 0.3-6 Hz, tops 35-100 % of v_max"}


def multisine(t, V, rng):
    k = int(rng.integers(4, 7))
    f = np.sort(np.exp(rng.uniform(np.log(0.2), np.log(8.0), k)))
    a = rng.uniform(0.5, 1.0, k) / np.sqrt(np.arange(1, k + 1))
    ph = rng.uniform(0, 2 * np.pi, k)
    s = (a[None, :] * np.sin(2 * np.pi * t[:, None] * f[None, :] + ph[None, :])).sum(1)
    s = s / np.max(np.abs(s)) * 0.44 * V
    u = 0.5 * V * _ramp_in(t, 1.0) + _ramp_in(t - 0.5, 2.0) * s
    return u, {"freqs_hz": f.round(3).tolist()}


def damped_sine(t, V, rng):
    T = t[-1]
    f1, f2 = rng.uniform(0.5, 3.0), rng.uniform(1.0, 5.0)
    tau1, tau2 = rng.uniform(1.0, 3.0), rng.uniform(1.0, 2.5)
    t2 = rng.uniform(0.45, 0.6) * T
    c = 0.5 * V
    u = c * (1 - np.exp(-t / tau1) * np.cos(2 * np.pi * f1 * t))
    m = t >= t2
    u1_at = c * (1 - np.exp(-t2 / tau1) * np.cos(2 * np.pi * f1 * t2))
    ts = t[m] - t2
    base = c + (u1_at - c) * np.exp(-ts / 0.05)
    u[m] = base + 0.9 * c * _ramp_in(ts, 0.05) * np.exp(-ts / tau2) * np.sin(2 * np.pi * f2 * ts)
    return u, {"f_hz": [round(f1, 3), round(f2, 3)], "tau_s": [round(tau1, 3), round(tau2, 3)]}


def staircase(t, V, rng):
    T = t[-1]
    kt, kv = [0.0], [0.0]
    tt = rng.uniform(0.3, 0.8)
    kt.append(tt)
    kv.append(0.0)
    n_up = int(rng.integers(3, 6))
    levels = list(np.sort(rng.uniform(0.1, 1.0, n_up)) * V)
    levels += list(np.sort(rng.uniform(0.0, 0.8, int(rng.integers(2, 5))))[::-1] * V)
    i = 0
    dt = t[1] - t[0]
    while tt < T:
        lv = levels[i % len(levels)]
        i += 1
        kt.append(tt + dt)
        kv.append(lv)
        tt += dt + rng.uniform(0.5, 2.0)
        kt.append(tt)
        kv.append(lv)
    return _pwl(kt, kv, t), {"levels_v": np.round(levels, 2).tolist()}


def raster(t, V, rng):
    T = t[-1]
    f = rng.uniform(2.0, 10.0)
    amp = rng.uniform(0.1, 0.3) * V
    ph = (t * f) % 1.0
    tri = amp * (1 - np.abs(2 * ph - 1))
    off = (V - amp) * rng.uniform(0.7, 1.0) * _ramp_in(t, T)
    return off + tri, {"line_hz": round(f, 3), "line_amp_v": round(amp, 2)}


def random_bl(t, V, rng):
    fs = 1.0 / (t[1] - t[0])
    fc = rng.uniform(1.0, 5.0)
    w = rng.standard_normal(t.size + 2000)
    b, a = signal.butter(4, fc / (fs / 2))
    s = signal.filtfilt(b, a, w)[1000 : 1000 + t.size]
    lo, hi = np.percentile(s, [0.5, 99.5])
    s = (s - lo) / (hi - lo) * 0.9 * V + 0.05 * V
    return np.clip(_ramp_in(t, 1.0) * s, 0, V), {"cutoff_hz": round(fc, 3)}


def minor_loops(t, V, rng):
    T = t[-1]
    rate = rng.uniform(60.0, 400.0) * V / 150.0
    kt, kv = [0.0], [0.0]
    while kt[-1] < T:
        c = rng.uniform(0.3, 0.7) * V
        a = min(c, V - c) * rng.uniform(0.85, 1.0)
        n = int(rng.integers(3, 6))
        amps = a * np.linspace(1.0, 0.15, n)
        for A in amps:
            for v in (c + A, c - A):
                kt.append(kt[-1] + abs(v - kv[-1]) / rate)
                kv.append(v)
    return _pwl(kt, kv, t), {"rate_v_per_s": round(rate, 2)}


_FUN = {
    "triangles": triangles,
    "multisine": multisine,
    "damped_sine": damped_sine,
    "staircase": staircase,
    "raster": raster,
    "random_bl": random_bl,
    "minor_loops": minor_loops,
}


def make(kind, duration, fs, V, rng):
    n = int(round(duration * fs))
    t = np.arange(n) / fs
    u, info = _FUN[kind](t, V, rng)
    u = np.clip(u, 0.0, V)
    u[0] = 0.0
    return t, u, info


def identification_input(V, fs=1000.0):
    """A classical PI identification input: full loading, then decaying triangles (all amplitudes)."""
    amps = np.linspace(1.0, 0.05, 20) * V
    kt, kv = [0.0], [0.0]
    for A in amps:
        for v in (A, 0.0):
            kt.append(kt[-1] + abs(v - kv[-1]) / (2 * V))
            kv.append(v)
    # plus decaying loops around the middle
    for A in np.linspace(0.5, 0.02, 15) * V:
        for v in (0.5 * V + A, 0.5 * V - A):
            kt.append(kt[-1] + abs(v - kv[-1]) / (2 * V))
            kv.append(v)
    t = np.arange(0, kt[-1], 1.0 / fs)
    return np.interp(t, kt, kv)

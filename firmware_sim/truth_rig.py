"""A "truth rig" for blind tests of the diagnosis: an actuator whose physics is written here
independently of ``hil.effects`` and ``hil.hysteresis``, every effect in another form than the
diagnosis candidate that should find it, so the diagnosis is never checked against its own code.

Forms (the diagnosis candidate in brackets):
- ``weights``: another PI model, twice as many operators at other thresholds, its weights bent
  (candidate: the model's thresholds, weights re-fitted by bounded least squares);
- ``creep``: a log-law creep ``gamma sum_k dv_k log10(1 + (t - t_k) / tau0)`` by FFT convolution,
  or (odd seeds) a stretched-exponential relaxation with zero static gain, so fast moves fall short
  and dwells creep back (candidate: six first-order relaxation modes, non-negative gains);
- ``dynamics``: a lightly damped continuous resonance with an amplifier pole, ``scipy.signal.lsim``
  (candidate: one bilinear second-order section);
- ``delay``: a band-limited fractional delay by an FFT phase shift, from below one sample to several
  (candidate: linear interpolation between samples);
- ``drift``: an exponential thermal drift ``D (1 - exp(-t / tau_th))`` (candidate: a linear ramp);
- ``rate_dependence``: thresholds that widen with the logarithm of the smoothed rate, unbounded
  (candidate: a Hill-law widening of the raw rate);
- ``asymmetry``: a quadratic output nonlinearity ``y + kappa y^2`` (candidate: dead zones);
- ``encoder_error``: sin/cos signals with offsets and a gain mismatch, interpolated by ``atan2``
  (candidate: two harmonics of the signal period);
- ``bandwidth``: an amplifier whose output stage is a damped second-order low-pass (a complex
  pole pair, zeta 0.6-0.95) with a faster real pole of the driver, continuous, ``lsim``
  (candidate: one or two real poles).

Noise: white (``noise`` m rms) plus, for null cases, a coloured part (``coloured`` m rms, an AR(1)
with a 0.3 s correlation time).
"""

from __future__ import annotations

import numpy as np
from scipy.signal import fftconvolve, lfilter, lsim

TRUTH_EFFECTS = (
    "weights",
    "creep",
    "dynamics",
    "delay",
    "drift",
    "rate_dependence",
    "asymmetry",
    "encoder_error",
    "bandwidth",
)


def excitation(duration: float = 20.0, dt: float = 1e-3, seed: int = 0, v_max: float = 250.0) -> tuple:
    """A rich test input [V]: triangles of several amplitudes and rates, steps with dwells, minor
    loops, in an order drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    pieces = []
    kinds = ["fast", "slow", "step", "minor", "fast", "step", "slow", "minor", "step"]
    rng.shuffle(kinds)
    v = 0.0
    total = 0.0
    i = 0
    while total < duration:
        kind = kinds[i % len(kinds)]
        i += 1
        if kind in ("fast", "slow"):
            amp = rng.uniform(0.4, 0.92) * v_max
            period = rng.uniform(0.4, 0.8) if kind == "fast" else rng.uniform(2.0, 3.5)
            tt = np.arange(0, period, dt)
            seg = np.interp(tt, [0, period / 2, period], [v, amp, rng.uniform(0, 0.2) * v_max])
            pieces.append(seg)
            v = seg[-1]
        elif kind == "step":
            level = rng.uniform(0.1, 0.9) * v_max
            hold = rng.uniform(1.0, 2.0)
            # a slew-limited step: a 40 ms raised-cosine transition
            s = 0.5 - 0.5 * np.cos(np.linspace(0, np.pi, max(2, int(0.04 / dt))))
            ramp = v + (level - v) * s
            pieces.append(np.concatenate([ramp, np.full(int(hold / dt), level)]))
            v = level
        else:  # minor loops around the current level
            center = min(max(v, 0.3 * v_max), 0.7 * v_max)
            tt = np.arange(0, 1.5, dt)
            seg = center + rng.uniform(0.05, 0.15) * v_max * np.sin(2 * np.pi * 2 * tt) * np.exp(-tt)
            seg = np.concatenate([np.linspace(v, center, max(2, int(0.05 / dt))), seg])
            pieces.append(seg)
            v = seg[-1]
        total = sum(p.size for p in pieces) * dt
    u = np.concatenate(pieces)[: int(round(duration / dt))]
    return np.arange(u.size) * dt, u


def _plays(v, r, widen):
    """Play outputs by plain per-sample clamping; thresholds widen by ``widen[k]`` [V]."""
    x = np.maximum(v[0] - r, np.minimum(v[0] + r, 0.0))
    out = np.empty((v.size, r.size))
    for k in range(v.size):
        rk = r + widen[k]
        x = np.minimum(np.maximum(x, v[k] - rk), v[k] + rk)
        out[k] = x
    return out


def _fractional_delay(y: np.ndarray, d: float) -> np.ndarray:
    """``y`` delayed by ``d`` samples, band-limited (FFT phase shift, the record padded by its ends)."""
    pad = 64 + int(np.ceil(d))
    z = np.concatenate([np.full(pad, y[0]), y, np.full(pad, y[-1])])
    f = np.fft.rfftfreq(z.size)
    out = np.fft.irfft(np.fft.rfft(z) * np.exp(-2j * np.pi * f * d), z.size)
    return out[pad : pad + y.size]


def truth_record(
    model,
    effects: dict[str, float],
    *,
    duration: float = 20.0,
    seed: int = 0,
    noise: float = 1e-9,
    coloured: float = 0.0,
    traj_seed: int | None = None,
    before: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, u, y)`` of the truth rig with hidden ``effects`` ``{name: magnitude}`` (magnitude 0..1
    scales each effect from about the noise floor to strong). ``seed`` draws the effect's form and
    the noise, ``traj_seed`` (default ``seed``) the trajectory, so a held-out recording of the same
    rig can follow another trajectory. ``before`` [s]: an earlier run of another excitation, then a
    2 s rest at 0 V, precede the recording unrecorded (a rig not demagnetised since: the recording
    starts in the remanent state that run left)."""
    rng = np.random.default_rng(1000 + seed)
    dt = 1e-3
    traj = seed if traj_seed is None else traj_seed
    t, u = excitation(duration, dt, traj, model.amplifier.v_max)
    n_rec = u.size
    if before > 0:
        _, u0 = excitation(before, dt, traj + 7919, model.amplifier.v_max)
        down = np.linspace(u0[-1], 0.0, max(2, int(0.2 / dt)))
        u = np.concatenate([u0, down, np.zeros(int(2.0 / dt)), u])
        t = np.arange(u.size) * dt
    v = np.clip(u, model.amplifier.v_min, model.amplifier.v_max)
    r = np.asarray(model.thresholds, float)
    w = np.asarray(model.weights, float)
    if "bandwidth" in effects:
        # the output stage into the piezo's capacitance: a second-order low-pass of natural
        # frequency fc, well damped (zeta 0.6-0.95: at most a slight peak), and a faster real pole of the
        # driver
        fc = 300.0 - 240.0 * effects["bandwidth"]  # Hz
        wn, zeta, p2 = 2 * np.pi * fc, rng.uniform(0.6, 0.95), 2 * np.pi * 6 * fc
        den = np.polymul([1.0, 2 * zeta * wn, wn * wn], [1.0, p2])
        _, v, _ = lsim(([wn * wn * p2], den), v - v[0], t)
        v = v + np.clip(u[0], model.amplifier.v_min, model.amplifier.v_max)
    # the material responds to a smoothed rate (about 3 ms)
    rate = lfilter([1 - np.exp(-dt / 3e-3)], [1, -np.exp(-dt / 3e-3)], np.gradient(v, dt))
    widen = effects.get("rate_dependence", 0.0) * 0.8 * np.log1p(np.abs(rate) / 200.0)
    if "weights" in effects:
        # another PI: operators half-way between the model's too, the weights bent along the loop
        m = effects["weights"]
        r2 = np.sort(np.concatenate([r, r[:-1] + np.diff(r) / 2, [r[-1] + (r[-1] - r[-2]) / 2]]))
        w2 = np.interp(r2, r, w) * 0.5
        bend = 1 + m * 0.06 * rng.choice([-1, 1]) * np.cos(np.pi * r2 / r2[-1] + rng.uniform(0, np.pi))
        y = _plays(v, r2, widen) @ (w2 * bend)
        y *= (w @ np.ones_like(w)) / (w2 @ np.ones_like(w2))
    else:
        y = _plays(v, r, widen) @ w
    if "creep" in effects:
        dv = np.diff(v, prepend=v[0])
        if seed % 2 == 0:  # log law: keeps growing
            gamma = effects["creep"] * 3e-10  # m/V per decade
            y = y + gamma * fftconvolve(dv, np.log10(1.0 + t / 0.01))[: v.size]
        else:  # zero static gain: the model was identified on slow data
            c = effects["creep"] * 8e-10  # m/V
            relax = np.exp(-((t / 0.3) ** 0.6))
            y = y - c * fftconvolve(dv, relax)[: v.size]
    if "asymmetry" in effects:
        y = y + effects["asymmetry"] * 5e2 * y * y  # 1/m: 50 nm at 10 um for magnitude 1
    if "dynamics" in effects:
        fn = 260.0 - 200.0 * effects["dynamics"]  # Hz: lower, more visible when stronger
        wn, z, pole = 2 * np.pi * fn, 0.03 + 0.04 * rng.uniform(), 2 * np.pi * 2000.0
        num = [wn * wn * pole]
        den = np.polymul([1.0, 2 * z * wn, wn * wn], [1.0, pole])
        y0 = y[0]
        _, y, _ = lsim((num, den), y - y0, t, X0=None)
        y = y + y0
    if "delay" in effects:
        y = _fractional_delay(y, 0.4 + 6.0 * effects["delay"] ** 1.5)
    if "drift" in effects:
        y = y + effects["drift"] * 60e-9 * (1 - np.exp(-t / 15.0))
    p = model.encoder.signal_period
    if "encoder_error" in effects:
        m = effects["encoder_error"]
        th = 2 * np.pi * y / p
        s = (1 + 0.02 * m) * np.sin(th) + 0.1 * m
        c = np.cos(th) + 0.05 * m
        err = np.angle(np.exp(1j * (np.arctan2(s, c) - th)))
        y = y + err * p / (2 * np.pi)
    y = y + noise * rng.standard_normal(y.size)
    if coloured:
        a = np.exp(-dt / 0.3)
        e = lfilter([np.sqrt(1 - a * a)], [1, -a], rng.standard_normal(y.size))
        y = y + coloured * e
    res = p / model.encoder.interpolation
    y = np.round(y / res) * res
    return t[:n_rec], u[-n_rec:], y[-n_rec:]

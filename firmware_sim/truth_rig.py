"""A "truth rig" for blind tests of the diagnosis: an actuator whose physics is written here
independently of ``hil.effects`` and ``hil.hysteresis``, in other model forms, so that the
diagnosis is never checked against its own candidate code with other numbers.

Forms (against the diagnosis candidates in brackets):
- ``weights``: the PI weights scaled per operator (candidate: the same PI, weights re-fitted);
- ``creep``: a log-law creep ``gamma * sum_k dv_k log10(1 + (t - t_k) / tau0)``, by FFT convolution
  (candidate: three first-order relaxation modes);
- ``dynamics``: a continuous mass-spring-damper resonance in series with an amplifier pole,
  simulated with ``scipy.signal.lsim`` (candidate: one bilinear second-order section);
- ``delay``: a whole-sample transport delay by indexing (candidate: fractional delay by interpolation);
- ``drift``: an exponential thermal drift ``D (1 - exp(-t / tau_th))`` (candidate: a linear ramp);
- ``rate_dependence``: thresholds that widen with the input rate, ``r_j + kappa |dv/dt|``
  (candidate: a viscous term ``c du/dt`` added to the output);
- ``asymmetry``: a quadratic output nonlinearity ``y + kappa y^2`` (candidate: ``a u^2``);
- ``encoder_error``: sin/cos signals with offsets and a gain mismatch, interpolated by ``atan2``
  (candidate: one sine per signal period).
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


def truth_record(
    model, effects: dict[str, float], *, duration: float = 20.0, seed: int = 0, noise: float = 1e-9
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, u, y)`` of the truth rig with hidden ``effects`` ``{name: magnitude}`` (magnitude 0..1
    scales each effect from barely visible to strong)."""
    rng = np.random.default_rng(1000 + seed)
    dt = 1e-3
    t, u = excitation(duration, dt, seed, model.amplifier.v_max)
    v = np.clip(u, model.amplifier.v_min, model.amplifier.v_max)
    r = np.asarray(model.thresholds, float)
    w = np.asarray(model.weights, float)
    # the material responds to a smoothed rate (about 3 ms): no one-sample flips at reversals
    rate = lfilter([1 - np.exp(-dt / 3e-3)], [1, -np.exp(-dt / 3e-3)], np.gradient(v, dt))
    if "weights" in effects:
        m = effects["weights"]
        w = w * (1 + m * rng.choice([-1, 1], w.size) * rng.uniform(0.5, 1.0, w.size) * 0.03)
    # thresholds widen with rate, saturating: 4 V * magnitude at rates well above 500 V/s
    widen = effects.get("rate_dependence", 0.0) * 4.0 * (1 - np.exp(-np.abs(rate) / 500.0))
    y = _plays(v, r, widen) @ w
    if "creep" in effects:
        gamma = effects["creep"] * 3e-10  # m/V per decade
        dv = np.diff(v, prepend=0.0)
        kernel = np.log10(1.0 + t / 0.01)
        y = y + gamma * fftconvolve(dv, kernel)[: v.size]
    if "asymmetry" in effects:
        y = y + effects["asymmetry"] * 5e2 * y * y  # 1/m: 50 nm at 10 um for magnitude 1
    if "dynamics" in effects:
        fn = 250.0 - 150.0 * effects["dynamics"]  # Hz: a lower, more visible resonance when stronger
        wn, z, pole = 2 * np.pi * fn, 0.08, 2 * np.pi * 2000.0
        num = [wn * wn * pole]
        den = np.polymul([1.0, 2 * z * wn, wn * wn], [1.0, pole])
        _, y, _ = lsim((num, den), y, t, X0=None)
    if "delay" in effects:
        d = max(1, int(round(2 + 10 * effects["delay"])))
        y = np.concatenate([np.full(d, y[0]), y[:-d]])
    if "drift" in effects:
        y = y + effects["drift"] * 60e-9 * (1 - np.exp(-t / 15.0))
    p = model.encoder.signal_period
    if "encoder_error" in effects:
        m = effects["encoder_error"]
        th = 2 * np.pi * y / p
        s = (1 + 0.02 * m) * np.sin(th) + 0.1 * m
        c = np.cos(th) + 0.05 * m
        # the interpolator's phase error, with the period count kept right
        err = np.angle(np.exp(1j * (np.arctan2(s, c) - th)))
        y = y + err * p / (2 * np.pi)
    y = y + noise * rng.standard_normal(y.size)
    res = p / model.encoder.interpolation
    return t, u, np.round(y / res) * res

"""Rate-dependent hysteresis: PI thresholds that grow with the input rate |dv/dt| so loops widen
with rate (rate-dependent Prandtl-Ishlinskii models: Al Janaideh, Su & Rakheja, Smart Mater.
Struct. 17 (2008) 035026, r_j = alpha j + beta |v'|; Al Janaideh & Krejci, IEEE/ASME T-Mech 18
(2013) 1498; Ang, Khosla & Riviere, IEEE/ASME T-Mech 12 (2007) 134).
The rate is |dv/dt| of the stack voltage low-passed with a 10 ms time constant.

forms:
  linear     : r_j(t) = r_j + beta * |v'_f|                       (additive, linear in rate)
  saturating : r_j(t) = r_j * (1 + a (1 - exp(-|v'_f|/nu0)))      (multiplicative, saturating)
  power      : r_j(t) = r_j + b * dr * (|v'_f|/nu0)^p, 0.3<p<0.7  (additive power law; dr = grid step)
with nu0 = 2 v_max per second (a full-range 1 Hz triangle).
"""

import numpy as np
from scipy import signal

from .pi import play_loop

FORMS = ("linear", "saturating", "power")


def draw(form, mag, rng, rig):
    V = rig["v_max"]
    if form == "linear":
        b = {1: (0.0005, 0.001), 2: (0.0015, 0.003), 3: (0.004, 0.008)}[mag]
        return {"form": form, "beta_s": float(rng.uniform(*b))}
    if form == "saturating":
        a = {1: (0.1, 0.2), 2: (0.25, 0.45), 3: (0.5, 0.9)}[mag]
        return {"form": form, "a": float(rng.uniform(*a)), "nu0_v_per_s": 2 * V}
    b = {1: (0.05, 0.1), 2: (0.12, 0.25), 3: (0.3, 0.5)}[mag]
    return {
        "form": form,
        "b": float(rng.uniform(*b)),
        "p": float(rng.uniform(0.3, 0.7)),
        "nu0_v_per_s": 2 * V,
    }


def describe(p):
    if p["form"] == "linear":
        return f"rate-dependent thresholds r_j+beta|v'|, beta={p['beta_s'] * 1e3:.2f} ms (V per V/s)"
    if p["form"] == "saturating":
        return f"rate-dependent thresholds r_j(1+a(1-exp(-|v'|/nu0))), a={p['a']:.3f}, nu0={p['nu0_v_per_s']:.0f} V/s"
    return f"rate-dependent thresholds r_j+b*dr*(|v'|/nu0)^p, b={p['b']:.3f}, p={p['p']:.3f}, nu0={p['nu0_v_per_s']:.0f} V/s"


def thresholds_t(p, r, v, dt):
    rate = np.abs(np.gradient(v, dt))
    a = np.exp(-dt / 0.01)
    rate = signal.lfilter([1 - a], [1, -a], rate)
    r = np.asarray(r, float)[None, :]
    if p["form"] == "linear":
        return r + p["beta_s"] * rate[:, None]
    if p["form"] == "saturating":
        return r * (1 + p["a"] * (1 - np.exp(-rate / p["nu0_v_per_s"])))[:, None]
    dr = r[0, 1] - r[0, 0] if r.shape[1] > 1 else 1.0
    return r + p["b"] * dr * ((rate / p["nu0_v_per_s"]) ** p["p"])[:, None]


def pi_rate(p, v, dt, thresholds, weights):
    R = thresholds_t(p, thresholds, v, dt)
    return play_loop(v, R) @ np.asarray(weights, float)

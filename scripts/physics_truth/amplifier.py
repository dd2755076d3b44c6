"""Amplifier between the command u and the voltage at the stack.

bandwidth forms (Fleming & Leang, "Design, Modeling and Control of Nanopositioning Systems",
Springer 2014, ch. on piezoelectric drives; Devasia, Eleftheriou & Moheimani, IEEE TCST 15 (2007)):
  one_pole : V/U = 1/(1 + s/wc)
  pole_pair: V/U = wc^2/(s^2 + 2 z wc s + wc^2), well damped (z 0.6-0.9)
  rc_load  : voltage amplifier with internal pole wa driving the stack capacitance C through its
             output resistance R:  V/U = 1/((1 + s/wa)(1 + s R C))
Outside forms: slew-rate limit |dv/dt| <= SR, output saturation v <= v_sat.
"""

import numpy as np
from scipy import signal

FORMS = ("one_pole", "pole_pair", "rc_load")


def draw(form, mag, rng, rig):
    fc = {1: (180.0, 300.0), 2: (60.0, 150.0), 3: (10.0, 40.0)}[mag]
    f = float(np.exp(rng.uniform(np.log(fc[0]), np.log(fc[1]))))
    if form == "one_pole":
        return {"form": form, "fc_hz": f}
    if form == "pole_pair":
        return {"form": form, "fn_hz": f, "zeta": float(rng.uniform(0.6, 0.9))}
    if form == "rc_load":
        C = float(rng.uniform(0.5e-6, 5e-6))
        R = 1.0 / (2 * np.pi * f * C)
        fa = float(rng.uniform(3.0, 6.0) * f)
        return {"form": form, "R_ohm": R, "C_farad": C, "fa_hz": fa, "f_rc_hz": f}
    raise ValueError(form)


def describe(p):
    if p["form"] == "one_pole":
        return f"one real pole 1/(1+s/wc), fc={p['fc_hz']:.1f} Hz"
    if p["form"] == "pole_pair":
        return f"pole pair wn^2/(s^2+2 z wn s+wn^2), fn={p['fn_hz']:.1f} Hz, zeta={p['zeta']:.2f}"
    return (
        f"RC load 1/((1+s/wa)(1+sRC)), R={p['R_ohm']:.1f} Ohm, C={p['C_farad'] * 1e6:.2f} uF "
        f"(f_RC={p['f_rc_hz']:.1f} Hz), amplifier pole fa={p['fa_hz']:.1f} Hz"
    )


def tf(p):
    if p["form"] == "one_pole":
        w = 2 * np.pi * p["fc_hz"]
        return [w], [1.0, w]
    if p["form"] == "pole_pair":
        w = 2 * np.pi * p["fn_hz"]
        return [w * w], [1.0, 2 * p["zeta"] * w, w * w]
    wa = 2 * np.pi * p["fa_hz"]
    tau = p["R_ohm"] * p["C_farad"]
    return [1.0], np.polymul([1.0 / wa, 1.0], [tau, 1.0]).tolist()


def lti(num, den, x, dt):
    """Simulate a continuous LTI system (from rest) on a piecewise-linear input: exact 'foh'."""
    b, a, _ = signal.cont2discrete((num, den), dt, method="foh")
    b = np.ravel(b)
    return signal.lfilter(b / a[0], np.asarray(a) / a[0], x)


def apply_bandwidth(p, v, dt):
    num, den = tf(p)
    return lti(num, den, v, dt)


def apply_slew(sr, v, dt):
    out = np.empty_like(v)
    y = v[0]
    step = sr * dt
    for k in range(v.size):
        y += min(max(v[k] - y, -step), step)
        out[k] = y
    return out

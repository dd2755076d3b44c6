"""Sin/cos incremental encoder with interpolation error (Heydemann, Appl. Opt. 20 (1981) 3382:
offsets, unequal amplitudes and non-quadrature phase; plus 3rd-harmonic distortion), then
atan2 interpolation, then quantisation to 'interpolation' counts per signal period.
phi = 2 pi (x + x0)/P;  s = (1+g) sin(phi) + h3 sin(3 phi) + o_s;  c = cos(phi + d) + h3 cos(3 phi) + o_c
x_meas = x + P/(2 pi) * wrap(atan2(s, c) - phi), re-zeroed at the start position (the counter
is zeroed at power-up).
forms:
  offset_gain    : offsets o_s, o_c and amplitude mismatch g (1st and 2nd order errors)
  phase_harmonic : quadrature phase error d and 3rd-harmonic h3 (2nd and 4th order errors)
"""

import numpy as np

FORMS = ("offset_gain", "phase_harmonic")


def draw(form, mag, rng, rig):
    # target error amplitude in metres, converted to relative signal errors for this period
    # (a phase error d or a harmonic h3 gives about half the position error of an offset of the
    # same relative size, hence the factor 2 for that form)
    A = {1: (6e-9, 9e-9), 2: (10e-9, 16e-9), 3: (18e-9, 30e-9)}[mag]
    e = tuple(2 * np.pi * a / rig["signal_period"] * (2.0 if form == "phase_harmonic" else 1.0) for a in A)
    x0 = float(rng.uniform(0, rig["signal_period"]))
    if form == "offset_gain":
        return {
            "form": form,
            "o_s": float(rng.uniform(*e) * rng.choice([-1, 1])),
            "o_c": float(rng.uniform(*e) * rng.choice([-1, 1])),
            "g": float(rng.uniform(*e) * rng.choice([-1, 1])),
            "d": 0.0,
            "h3": 0.0,
            "x0_m": x0,
        }
    return {
        "form": form,
        "o_s": 0.0,
        "o_c": 0.0,
        "g": 0.0,
        "d": float(rng.uniform(*e) * rng.choice([-1, 1])),
        "h3": float(rng.uniform(*e) * 0.5 * rng.choice([-1, 1])),
        "x0_m": x0,
    }


def describe(p):
    return (
        f"sin/cos interpolation error ({p['form']}): o_s={p['o_s']:+.3f}, o_c={p['o_c']:+.3f}, "
        f"gain={p['g']:+.3f}, phase={p['d']:+.3f} rad, h3={p['h3']:+.3f}; atan2 then count quantisation"
    )


def error(p, x, P):
    phi = 2 * np.pi * (x + p["x0_m"]) / P
    s = (1 + p["g"]) * np.sin(phi) + p["h3"] * np.sin(3 * phi) + p["o_s"]
    c = np.cos(phi + p["d"]) + p["h3"] * np.cos(3 * phi) + p["o_c"]
    e = np.angle(np.exp(1j * (np.arctan2(s, c) - phi)))
    return P / (2 * np.pi) * e


def measure(p, x, P):
    """Interpolated position (no noise, no quantisation)."""
    if p is None:
        return x
    return x + error(p, x, P) - error(p, np.zeros(1), P)[0]


def quantise(y, q):
    return np.round(y / q) * q

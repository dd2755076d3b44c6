"""Structural dynamics of the stage between the (quasi-static) stack displacement and the
measured carriage position, unity DC gain.

forms (Fleming & Leang 2014, ch. 2 'mechanical design / modal analysis'; Devasia et al. 2007;
Croft, Shed & Devasia, J. Dyn. Syst. Meas. Control 123 (2001) 35):
  one_mode : mass-spring-damper  G = wn^2/(s^2 + 2 z wn s + wn^2)
  two_modes: modal sum           G = sum_i k_i wi^2/(s^2 + 2 z_i wi s + wi^2), sum k_i = 1
"""

import numpy as np

from .amplifier import lti

FORMS = ("one_mode", "two_modes")


def draw(form, mag, rng, rig):
    fny = 0.4 * rig["fs_hz"]
    z = {1: (0.1, 0.3), 2: (0.05, 0.15), 3: (0.02, 0.08)}[mag]
    fr = {1: (200.0, 800.0), 2: (80.0, 400.0), 3: (50.0, 150.0)}[mag]
    fr = (min(fr[0], 0.5 * fny), min(fr[1], fny))
    if form == "one_mode":
        f = float(np.exp(rng.uniform(np.log(fr[0]), np.log(fr[1]))))
        return {"form": form, "fn_hz": f, "zeta": float(rng.uniform(*z))}
    f1 = float(np.exp(rng.uniform(np.log(fr[0] / 2), np.log(min(fr[1], fny / 2)))))
    f1 = max(f1, 50.0)
    f2 = float(min(f1 * rng.uniform(1.8, 3.5), min(800.0, fny)))
    k2 = float(rng.uniform(0.1, 0.35))
    return {
        "form": form,
        "fn_hz": [f1, f2],
        "zeta": [float(rng.uniform(*z)), float(rng.uniform(*z))],
        "k": [1 - k2, k2],
    }


def describe(p):
    if p["form"] == "one_mode":
        return f"one mode (mass-spring-damper) wn^2/(s^2+2 z wn s+wn^2), fn={p['fn_hz']:.1f} Hz, zeta={p['zeta']:.3f}"
    return (
        "two-mode modal sum sum k_i wi^2/(s^2+2 z_i wi s+wi^2), fn=[%.1f, %.1f] Hz, zeta=[%.3f, %.3f], k=[%.2f, %.2f]"
        % (*p["fn_hz"], *p["zeta"], *p["k"])
    )


def apply(p, x, dt):
    if p["form"] == "one_mode":
        w = 2 * np.pi * p["fn_hz"]
        return lti([w * w], [1.0, 2 * p["zeta"] * w, w * w], x, dt)
    y = np.zeros_like(x)
    for f, z, k in zip(p["fn_hz"], p["zeta"], p["k"]):
        w = 2 * np.pi * f
        y += lti([k * w * w], [1.0, 2 * z * w, w * w], x, dt)
    return y

"""Slow position drift not caused by u, added to the position (each recording its own session).

forms (thermal drift of nanopositioners and SPMs: Fleming & Leang 2014; Mokaberi & Requicha,
IEEE T-ASE 3 (2006) 199 'Drift compensation for automatic nanomanipulation with SPMs'):
  thermal     : warm-up  d(t) = A (1 - exp(-t/tau))
  ambient     : ramp plus slow cycle  d(t) = b t + c sin(2 pi t/P + phi) - c sin(phi)
  random_walk : mount random walk, integrated white noise smoothed by a 1 s low-pass,
                scaled to a given RMS step size
"""

import numpy as np
from scipy import signal

FORMS = ("thermal", "ambient", "random_walk")


def draw(form, mag, rng, rig):
    A = {1: (30e-9, 60e-9), 2: (80e-9, 150e-9), 3: (200e-9, 400e-9)}[mag]
    if form == "thermal":
        return {
            "form": form,
            "A_m": float(rng.uniform(*A) * rng.choice([-1, 1])),
            "tau_s": float(rng.uniform(3.0, 15.0)),
        }
    if form == "ambient":
        return {
            "form": form,
            "ramp_m_per_s": float(rng.uniform(*A) / 15.0 * rng.choice([-1, 1])),
            "cycle_amp_m": float(rng.uniform(*A) * 0.5),
            "cycle_period_s": float(rng.uniform(5.0, 20.0)),
        }
    if form == "random_walk":
        return {"form": form, "sigma_m_per_sqrt_s": float(rng.uniform(*A) / np.sqrt(10.0))}
    raise ValueError(form)


def describe(p):
    if p["form"] == "thermal":
        return f"thermal warm-up A(1-exp(-t/tau)), A={p['A_m'] * 1e9:.1f} nm, tau={p['tau_s']:.2f} s"
    if p["form"] == "ambient":
        return (
            f"ambient ramp b*t plus slow cycle c*sin(2pi t/P+phi), b={p['ramp_m_per_s'] * 1e9:.2f} nm/s, "
            f"c={p['cycle_amp_m'] * 1e9:.1f} nm, P={p['cycle_period_s']:.1f} s, phi random per recording"
        )
    return f"random walk of the mount (Wiener process, 1 s smoothing), sigma={p['sigma_m_per_sqrt_s'] * 1e9:.1f} nm/sqrt(s)"


def realise(p, t, rng):
    """Drift signal on the time grid t (starts at 0); rng gives this recording's realisation."""
    if p["form"] == "thermal":
        return p["A_m"] * (1 - np.exp(-t / p["tau_s"]))
    if p["form"] == "ambient":
        phi = rng.uniform(0, 2 * np.pi)
        return p["ramp_m_per_s"] * t + p["cycle_amp_m"] * (
            np.sin(2 * np.pi * t / p["cycle_period_s"] + phi) - np.sin(phi)
        )
    dt = t[1] - t[0]
    w = rng.standard_normal(t.size) * p["sigma_m_per_sqrt_s"] * np.sqrt(dt)
    d = np.cumsum(w)
    a = np.exp(-dt / 1.0)
    d = signal.lfilter([1 - a], [1, -a], d)
    return d - d[0]

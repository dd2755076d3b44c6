"""Creep after voltage changes, acting on the hysteresis output h(t) as a linear superposition
of step responses: x(t) = h(t) + sum_m dh(t_m) g(t - t_m), g(0) = 0.

forms:
  log    : g(t) = gamma * log10(1 + t/t0)   (log creep y(t) = y0 (1 + gamma log10(t/t0)):
           Jung & Gweon, Rev. Sci. Instrum. 71 (2000) 1896; Devasia et al., IEEE TCST 15 (2007))
  power  : g(t) = kappa * (t/1 s)^alpha / Gamma(1+alpha)   (fractional-order / power-law creep,
           step response of a fractional integrator element; e.g. Liu, Shan, Gabbert & Qi,
           Smart Mater. Struct. 22 (2013) 115020)
  kuhnen : bank of linear creep operators (relaxation spectrum), z_i' = (h - z_i)/tau_i,
           x = h + sum_i c_i z_i, tau_i log-spaced (Krejci & Kuhnen, IEE Proc. Control Theory
           Appl. 148 (2001) 185; Kuhnen, Eur. J. Control 9 (2003) 407)
"""

import math

import numpy as np
from scipy import signal

FORMS = ("log", "power", "kuhnen")


def draw(form, mag, rng, rig):
    if form == "log":
        g = {1: (0.006, 0.012), 2: (0.015, 0.03), 3: (0.035, 0.06)}[mag]
        return {
            "form": form,
            "gamma_per_decade": float(rng.uniform(*g)),
            "t0_s": float(rng.uniform(0.05, 0.2)),
        }
    if form == "power":
        k = {1: (0.006, 0.012), 2: (0.015, 0.03), 3: (0.035, 0.06)}[mag]
        return {"form": form, "kappa": float(rng.uniform(*k)), "alpha": float(rng.uniform(0.15, 0.4))}
    if form == "kuhnen":
        n = int(rng.integers(3, 6))
        taus = np.logspace(np.log10(rng.uniform(0.02, 0.1)), np.log10(rng.uniform(5.0, 30.0)), n)
        tot = {1: (0.01, 0.02), 2: (0.025, 0.05), 3: (0.06, 0.1)}[mag]
        c = rng.uniform(0.5, 1.5, n)
        c = c / c.sum() * rng.uniform(*tot)
        return {"form": form, "tau_s": taus.tolist(), "c": c.tolist()}
    raise ValueError(form)


def describe(p):
    if p["form"] == "log":
        return f"log creep, step response 1+gamma*log10(1+t/t0), gamma={p['gamma_per_decade']:.4f}/decade, t0={p['t0_s']:.3f} s"
    if p["form"] == "power":
        return f"fractional power-law creep, g(t)=kappa*t^alpha/Gamma(1+alpha), kappa={p['kappa']:.4f}, alpha={p['alpha']:.3f}"
    return (
        "Kuhnen linear creep-operator bank x=h+sum c_i z_i, tau_i z_i'=h-z_i, tau=["
        + ",".join(f"{v:.3g}" for v in p["tau_s"])
        + "] s, c=["
        + ",".join(f"{v:.4f}" for v in p["c"])
        + "]"
    )


def apply(p, h, dt):
    n = h.size
    if p["form"] in ("log", "power"):
        t = np.arange(n) * dt
        if p["form"] == "log":
            g = p["gamma_per_decade"] * np.log10(1.0 + t / p["t0_s"])
        else:
            g = p["kappa"] * t ** p["alpha"] / math.gamma(1.0 + p["alpha"])
        dh = np.diff(h, prepend=0.0)
        return h + signal.fftconvolve(dh, g)[:n]
    x = h.copy()
    for tau, c in zip(p["tau_s"], p["c"]):
        a = math.exp(-dt / tau)
        x += c * signal.lfilter([1 - a], [1.0, -a], h)
    return x

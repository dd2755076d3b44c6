"""Effects outside the diagnosis vocabulary (kind 'outside').

slew          : amplifier slew-rate limit |dv/dt| <= SR (accept bandwidth, rate_dependence)
                (Fleming & Leang 2014: slew/current limit of piezo drives, i = C dv/dt)
clip          : amplifier output saturation v <= v_sat < v_max (accept asymmetry)
backlash      : backlash (play of half-width b) in a lever/flexure mechanism after the stack
                (Tao & Kokotovic, 'Adaptive Control of Systems with Actuator and Sensor
                Nonlinearities', 1996) (accept thresholds)
deadzone      : dead zone of a lever contact near the origin, static (Tao & Kokotovic 1996)
                (accept asymmetry)
load_gain_step: load-dependent gain change mid-record (a mass/preload added), smooth 50 ms
                step of the stage gain by (1+g) at t_sw (accept weights)
thermal_gain  : temperature-dependent gain (piezo coefficient vs temperature) while the
                stack warms up: gain 1 + k(1 - exp(-t/tau)) (accept weights, drift)
"""

import numpy as np

from .pi import play_const

FORMS = ("slew", "clip", "backlash", "deadzone", "load_gain_step", "thermal_gain")
ACCEPT = {
    "slew": ["bandwidth", "rate_dependence"],
    "clip": ["asymmetry"],
    "backlash": ["thresholds"],
    "deadzone": ["asymmetry"],
    "load_gain_step": ["weights"],
    "thermal_gain": ["weights", "drift"],
}


def draw(form, mag, rng, rig):
    V = rig["v_max"]
    if form == "slew":
        sr = {1: (2500.0, 5000.0), 2: (600.0, 1500.0), 3: (200.0, 500.0)}[mag]
        return {"form": form, "slew_v_per_s": float(rng.uniform(*sr) * V / 150.0)}
    if form == "clip":
        return {"form": form, "v_sat": float(rng.uniform(0.75, 0.9) * V)}
    if form == "backlash":
        return {"form": form, "half_width_m": float(rng.uniform(20e-9, 60e-9) * (1 + mag))}
    if form == "deadzone":
        return {"form": form, "width_m": float(rng.uniform(0.03, 0.08) * rig["stroke_m"])}
    if form == "load_gain_step":
        return {
            "form": form,
            "g": float(rng.uniform(0.03, 0.08) * rng.choice([-1, 1])),
            "t_frac": float(rng.uniform(0.3, 0.7)),
        }
    if form == "thermal_gain":
        return {
            "form": form,
            "k": float(rng.uniform(0.02, 0.05) * rng.choice([-1, 1])),
            "tau_s": float(rng.uniform(4.0, 12.0)),
        }
    raise ValueError(form)


def describe(p):
    f = p["form"]
    if f == "slew":
        return f"amplifier slew-rate limit {p['slew_v_per_s']:.0f} V/s"
    if f == "clip":
        return f"amplifier output saturation at {p['v_sat']:.1f} V"
    if f == "backlash":
        return f"lever backlash (play) of half-width {p['half_width_m'] * 1e9:.1f} nm after the stack"
    if f == "deadzone":
        return f"lever dead zone {p['width_m'] * 1e9:.1f} nm at the origin (static)"
    if f == "load_gain_step":
        return f"load-dependent gain step x(1+g) at {p['t_frac']:.2f} of the record, g={p['g']:+.3f}"
    return f"temperature-dependent gain 1+k(1-exp(-t/tau)), k={p['k']:+.3f}, tau={p['tau_s']:.1f} s"


def mechanism(p, x, t, X):
    f = p["form"]
    if f == "backlash":
        return play_const(x, [p["half_width_m"]])[:, 0]
    if f == "deadzone":
        w = p["width_m"]
        return np.maximum(x - w, 0.0) * X / (X - w) + np.minimum(x, 0.0)
    if f == "load_gain_step":
        ts = p["t_frac"] * t[-1]
        s = 0.5 + 0.5 * np.tanh((t - ts) / 0.025)
        return x * (1 + p["g"] * s)
    if f == "thermal_gain":
        return x * (1 + p["k"] * (1 - np.exp(-t / p["tau_s"])))
    return x

"""Pure transport lag between command and measurement (0.3-5 samples, fractional too).

forms (sampled-data latency, e.g. Franklin, Powell & Workman, 'Digital Control of Dynamic
Systems'; the DBO data README notes a one-sample sensor delay):
  transport : continuous lag e^{-s tau} of the position at the sensor, tau = d/fs, d fractional
  command   : latency of the command path (bus/DAC) before the amplifier, tau = d/fs fractional
  sensor    : integer-sample latency of the sensor read-out buffer, y_k = x_{k-d}
"""

import numpy as np

FORMS = ("transport", "command", "sensor")


def draw(form, mag, rng, rig):
    if form == "sensor":
        return {
            "form": form,
            "samples": int({1: 1, 2: 2, 3: 4}[mag] + (rng.integers(0, 2) if mag == 3 else 0)),
        }
    d = {1: (0.3, 0.9), 2: (1.1, 2.6), 3: (2.8, 5.0)}[mag]
    return {"form": form, "samples": float(rng.uniform(*d))}


def describe(p):
    if p["form"] == "transport":
        return f"continuous transport lag of the measured position, {p['samples']:.3f} samples"
    if p["form"] == "command":
        return f"command-path latency before the amplifier, {p['samples']:.3f} samples"
    return f"sensor read-out latency, integer {p['samples']} samples"


def shift(x, n_fine):
    """Delay a signal on the fine grid by n_fine (fractional) fine samples, linear interpolation;
    before t=0 the signal is at rest (its value at t=0)."""
    k = np.arange(x.size) - n_fine
    return np.interp(k, np.arange(x.size), x, left=x[0])

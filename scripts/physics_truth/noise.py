"""Sensor noise (not position): white noise on every case; null-case forms
white : white Gaussian sensor noise only
hum   : mains hum 50 or 60 Hz (+ 3rd harmonic) picked up in the sensor chain
ar    : slow AR(1) sensor noise, pole 0.99-0.998
flicker: 1/f noise (FFT-shaped, 0.05 Hz .. fs/2)
quant : quantisation only (coarse interpolation of the encoder; white noise at 1 nm)
"""

import numpy as np


def extra(p, t, rng):
    n = t.size
    if p is None or p["form"] in ("white", "quant"):
        return np.zeros(n)
    if p["form"] == "hum":
        ph = rng.uniform(0, 2 * np.pi, 2)
        return p["amp_m"] * np.sin(2 * np.pi * p["f_hz"] * t + ph[0]) + p["amp3_m"] * np.sin(
            2 * np.pi * 3 * p["f_hz"] * t + ph[1]
        )
    if p["form"] == "ar":
        w = rng.standard_normal(n)
        from scipy import signal

        e = signal.lfilter([1.0], [1.0, -p["pole"]], w)
        return e / np.std(e) * p["rms_m"]
    if p["form"] == "flicker":
        fs = 1.0 / (t[1] - t[0])
        f = np.fft.rfftfreq(n, 1 / fs)
        spec = (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size)) / np.sqrt(np.maximum(f, 0.05))
        spec[0] = 0
        e = np.fft.irfft(spec, n)
        return e / np.std(e) * p["rms_m"]
    raise ValueError(p["form"])


def draw_null(form, rng):
    if form == "white":
        return {"form": form}
    if form == "hum":
        a = float(rng.uniform(3e-9, 10e-9))
        return {
            "form": form,
            "f_hz": float(rng.choice([50.0, 60.0])),
            "amp_m": a,
            "amp3_m": a * float(rng.uniform(0.1, 0.4)),
        }
    if form == "ar":
        return {
            "form": form,
            "pole": float(rng.uniform(0.99, 0.998)),
            "rms_m": float(rng.uniform(3e-9, 10e-9)),
        }
    if form == "flicker":
        return {"form": form, "rms_m": float(rng.uniform(3e-9, 10e-9))}
    if form == "quant":
        return {"form": form, "interpolation": int(rng.choice([64, 128]))}
    raise ValueError(form)


def describe(p):
    f = p["form"]
    if f == "white":
        return "white Gaussian sensor noise only"
    if f == "hum":
        return f"mains hum {p['f_hz']:.0f} Hz, {p['amp_m'] * 1e9:.1f} nm + 3rd harmonic {p['amp3_m'] * 1e9:.1f} nm, in the sensor"
    if f == "ar":
        return f"AR(1) sensor noise pole {p['pole']:.4f}, {p['rms_m'] * 1e9:.1f} nm RMS"
    if f == "flicker":
        return f"1/f sensor noise, {p['rms_m'] * 1e9:.1f} nm RMS"
    return f"coarse quantisation only ({p['interpolation']} counts per signal period)"

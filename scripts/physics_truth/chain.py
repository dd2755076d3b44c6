"""The physics chain, simulated on an internal grid 10x the output rate:
u -> [command latency] -> amplifier (bandwidth, slew, saturation) -> v at the stack
  -> [GPI envelope] -> PI hysteresis (truth weights/thresholds, rate dependence) -> creep
  -> static output map (asymmetry) -> [lever mechanism / gain changes] -> stage dynamics
  -> + drift -> [transport lag] -> sample at fs -> encoder (interpolation error) -> [sensor latency]
  -> + sensor noise -> quantisation to signal_period/interpolation.
"""

import numpy as np

from . import amplifier, asymmetry, creep, delay, drift, dynamics, encoder, noise, outside, rate
from .pi import pi_output

OVERSAMPLE = 10


def truth_pi(rig, eff):
    if "thresholds" in eff:
        return eff["thresholds"]["thresholds_truth"], eff["thresholds"]["weights_truth"]
    if "weights" in eff:
        return rig["thresholds"], eff["weights"]["weights_truth"]
    return rig["thresholds"], rig["weights"]


CONTINUOUS = ("bandwidth", "dynamics")


def oversample(eff, out):
    """Internal grid factor: 10x where continuous dynamics or sub-sample lags need it, else 1
    (the PI of the piecewise-linear command is exact at the samples either way)."""
    if any(k in eff for k in CONTINUOUS) or (out and out["form"] in ("slew", "clip")):
        return OVERSAMPLE
    if "delay" in eff and eff["delay"]["form"] != "sensor":
        return OVERSAMPLE
    return 1


def position(rig, eff, out, t, u, drift_seed):
    """Noise-free measured position at the samples (incl. encoder error if present)."""
    M = rig["oversample"]
    fs = rig["fs_hz"]
    dt = 1.0 / (fs * M)
    nf = (t.size - 1) * M + 1
    tf = np.arange(nf) * dt
    v = np.interp(tf, t, u)
    V = rig["v_max"]
    if "delay" in eff and eff["delay"]["form"] == "command":
        v = delay.shift(v, eff["delay"]["samples"] * M)
    if "bandwidth" in eff:
        v = amplifier.apply_bandwidth(eff["bandwidth"], v, dt)
    if out and out["form"] == "slew":
        v = amplifier.apply_slew(out["slew_v_per_s"], v, dt)
    if out and out["form"] == "clip":
        v = np.minimum(v, out["v_sat"])
    if "asymmetry" in eff:
        v = asymmetry.input_map(eff["asymmetry"], v, V)
    r, w = truth_pi(rig, eff)
    if "rate_dependence" in eff:
        h = rate.pi_rate(eff["rate_dependence"], v, dt, r, w)
    else:
        h = pi_output(v, r, w)
    x = creep.apply(eff["creep"], h, dt) if "creep" in eff else h
    if "asymmetry" in eff:
        x = asymmetry.output_map(eff["asymmetry"], x, rig["stroke_m"])
    if out:
        x = outside.mechanism(out, x, tf, rig["stroke_m"])
    if "dynamics" in eff:
        x = dynamics.apply(eff["dynamics"], x, dt)
    if "drift" in eff:
        x = x + drift.realise(eff["drift"], tf, np.random.default_rng(drift_seed))
    if "delay" in eff and eff["delay"]["form"] == "transport":
        x = delay.shift(x, eff["delay"]["samples"] * M)
    xs = x[::M]
    y = encoder.measure(eff.get("encoder_error"), xs, rig["signal_period"])
    if "delay" in eff and eff["delay"]["form"] == "sensor":
        d = eff["delay"]["samples"]
        y = np.concatenate((np.full(d, y[0]), y[:-d]))
    return y


def sensor_noise(rig, t, noise_seed):
    rng = np.random.default_rng(noise_seed)
    white = rng.standard_normal(t.size) * rig["noise_sigma_m"]
    return white + noise.extra(rig.get("null_noise"), t, rng)


def measure(rig, y_clean, t, noise_seed):
    q = rig["signal_period"] / rig["interpolation"]
    return encoder.quantise(y_clean + sensor_noise(rig, t, noise_seed), q)

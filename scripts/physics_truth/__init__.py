"""Independent physics truth generator for piezo-actuator sim-to-real diagnosis benchmarks.

Written from the literature only (see README.md): Prandtl-Ishlinskii hysteresis plus hidden
effects (creep, dynamics, amplifier bandwidth, delay, drift, rate dependence, asymmetry,
encoder interpolation error) and 'outside' effects, sampled into CSV recordings.
"""

__all__ = [
    "pi",
    "trajectories",
    "amplifier",
    "creep",
    "dynamics",
    "drift",
    "delay",
    "rate",
    "asymmetry",
    "encoder",
    "noise",
    "outside",
    "chain",
    "cases",
]

"""The actuator's physics, one copy shared by the simulator (``firmware_sim``) and the diagnosis.

``AmplifierModel`` (range, slew, DAC, bandwidth), ``Actuator`` (PI hysteresis plus the effects of
the model file) and ``EncoderModel`` (noise, quantisation to counts). Each has a streaming
``step`` for the simulator's tick and an array form for replaying recordings.
"""

from hil.physics.actuator import Actuator
from hil.physics.amplifier import AmplifierModel
from hil.physics.encoder import EncoderModel

__all__ = ["Actuator", "AmplifierModel", "EncoderModel", "simulate_chain"]


def simulate_chain(model, t, u, seed=None, noise=True):
    """Replay commanded voltages ``u`` [V] at times ``t`` [s] through amplifier, actuator and
    encoder; returns the measured position [m]."""
    import numpy as np

    t = np.asarray(t, float)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1e-3
    v = AmplifierModel(model.amplifier, dt).apply(np.asarray(u, float))
    y = Actuator(model).simulate(t, v)
    return EncoderModel(model.encoder, seed=seed, noise=noise).apply(y)

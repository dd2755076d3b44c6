"""Physical effects the PI model lacks, one module each, shared by the simulator and the diagnosis.

Every effect is a small class with named parameters (SI units), built from a model file's
``[effects.NAME]`` table. It acts on the chain ``u -> PI -> y -> sensor`` in one of three stages:

- ``input``: acts on the hysteresis and its output (creep, rate dependence, asymmetry);
- ``output``: transforms the position ``y`` (dynamics, delay, drift);
- ``sensor``: transforms the measured position (encoder interpolation error).

``apply(t, u, y)`` works on whole arrays (for fitting); ``stepper(dt)`` returns an object whose
``step(u, y, t)`` does the same one sample at a time (for the simulator's tick). Both use the same
coefficients, so the streaming and batch forms agree.
"""

from __future__ import annotations

from hil.effects.asymmetry import Asymmetry
from hil.effects.base import Effect, apply_effects
from hil.effects.creep import Creep
from hil.effects.delay import Delay
from hil.effects.drift import Drift
from hil.effects.dynamics import Dynamics
from hil.effects.interpolation_error import InterpolationError
from hil.effects.rate_dependence import RateDependence

EFFECTS: dict[str, type[Effect]] = {
    cls.name: cls for cls in (Creep, Dynamics, Delay, Drift, RateDependence, Asymmetry, InterpolationError)
}

__all__ = ["EFFECTS", "Effect", "apply_effects", "build_effects", "in_chain_order"]

_STAGE_ORDER = {"input": 0, "output": 1, "sensor": 2}


def in_chain_order(effects: list[Effect]) -> list[Effect]:
    """Effects sorted into the order of the physical chain (stable within a stage)."""
    return sorted(effects, key=lambda e: (_STAGE_ORDER[e.stage], e.rank))


def build_effects(config: dict[str, dict]) -> list[Effect]:
    """Effects from a model's ``effects`` table, in the order of the physical chain."""
    return in_chain_order([EFFECTS[name].from_params(params) for name, params in config.items()])

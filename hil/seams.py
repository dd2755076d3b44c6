"""The loop's seams as ``typing.Protocol``s: what ``HilLoop`` needs of its bus, feedforward,
feedback, recorder and CAN logger (python-can's ``BusABC`` is the bus's own contract).

Any object with these methods fits; none has to inherit from anything here. Units: ``y_d``, ``e``,
positions [m]; voltages [V]; times [s].
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import can

Bus = can.BusABC  # the bus seam is python-can's own ABC


@runtime_checkable
class Feedforward(Protocol):
    """``step(y_d) -> u_ff`` [m -> V], one call per tick; ``describe()`` for the sidecar."""

    def step(self, y_d: float, /) -> float: ...

    def describe(self) -> dict[str, Any]: ...


@runtime_checkable
class Feedback(Protocol):
    """``step(e) -> u_fb`` [m -> V]; ``limit(u_fb)`` after clipping (anti-windup); ``u_prev``,
    the output held on a tick without a fresh measurement."""

    u_prev: float

    def step(self, e: float, /) -> float: ...

    def limit(self, u_fb: float, /) -> None: ...


@runtime_checkable
class Recorder(Protocol):
    """``write(t, u, y, y_ref, e, u_ff, u_fb, fresh)`` once per tick (``fresh`` 1 when ``y`` is
    the tick's new measurement, 0 when no valid answer came and ``y`` is held);
    ``close(**extra)`` at the end (the loop passes ``statistics=``)."""

    def write(
        self, t: float, u: float, y: float, y_ref: float, e: float, u_ff: float, u_fb: float, fresh: float, /
    ) -> None: ...

    def close(self, **extra: Any) -> None: ...


@runtime_checkable
class CanLogger(Protocol):
    """Called with every frame sent or received; ``close()`` at the end."""

    def __call__(self, msg: can.Message, /) -> None: ...

    def close(self) -> None: ...


__all__ = ["Bus", "Feedforward", "Feedback", "Recorder", "CanLogger"]

"""Reference trajectories ``y_ref(t)`` [m]: step, piecewise constant (Fig. 2), the Procedure 2
staircase (Fig. 7), triangles (Fig. 8), and a reference read from a CSV file.

Each is a plain ``Trajectory``: breakpoint times [s] and values [m], interpolated linearly
between breakpoints, so that it is sampled at any loop rate without stair-steps; a jump is two
breakpoints at the same time (the value is the second from that time on).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from hil.model import Model


@dataclass
class Trajectory:
    """A reference through breakpoints ``(t, y)``, linear between them (a jump: two breakpoints at
    one time); ``segments`` lists ``(t_start, t_end)`` of constant parts, if any."""

    t: np.ndarray
    y: np.ndarray
    name: str = "custom"
    segments: list[tuple[float, float]] = field(default_factory=list)

    @property
    def duration(self) -> float:
        """The time of the last sample [s]."""
        return float(self.t[-1]) if self.t.size else 0.0

    def sample(self, dt: float, duration: float | None = None) -> np.ndarray:
        """Values at ``k dt`` for ``k = 0 .. duration/dt - 1``: linear between breakpoints, the
        later value at a jump, the last value after the end."""
        d = self.duration if duration is None else duration
        n = max(1, int(round(d / dt)))
        tk = np.arange(n) * dt
        t, y = self.t, self.y
        i = np.clip(np.searchsorted(t, tk + 1e-12, side="right") - 1, 0, t.size - 1)
        j = np.minimum(i + 1, t.size - 1)
        span = t[j] - t[i]
        w = np.clip((tk - t[i]) / np.where(span > 0, span, 1.0), 0.0, 1.0)
        return y[i] + np.where(span > 0, w, 0.0) * (y[j] - y[i])

    def then(self, other: Trajectory) -> Trajectory:
        """This reference followed by ``other`` (its times and segments shifted; a jump where
        ``other`` starts elsewhere than this one ends)."""
        shift = self.duration
        t = np.concatenate([self.t, other.t + shift])
        y = np.concatenate([self.y, other.y])
        segs = self.segments + [(a + shift, b + shift) for a, b in other.segments]
        return Trajectory(t, y, f"{self.name}+{other.name}", segs)

    def describe(self) -> dict:
        """Name, duration and range, for the recording's sidecar."""
        return {
            "name": self.name,
            "duration": self.duration,
            "y_min": float(self.y.min()),
            "y_max": float(self.y.max()),
        }


def settle_time(alpha: float, beta: float, k: float, n_tau: float = 8.0) -> float:
    """Hold time [s] for the transients of ``e = (s + alpha)/(s + alpha + beta k)`` to die out."""
    pole = alpha + beta * k
    if pole <= 0:
        raise ValueError("the closed loop is not stable with this controller and gain")
    return n_tau / pole


def piecewise_constant(
    levels: ArrayLike, hold: float, dt: float = 1e-4, name: str = "piecewise"
) -> Trajectory:
    """Levels [m] held ``hold`` seconds each (Fig. 2)."""
    levels = np.asarray(levels, float)
    if hold <= 0:
        raise ValueError("hold must be positive")
    starts = np.arange(levels.size) * hold
    segs = [(float(a), float(a + hold)) for a in starts]
    t = np.concatenate([[0.0], np.repeat(starts[1:], 2), [levels.size * hold]])  # a jump at each start
    return Trajectory(t, np.repeat(levels, 2), name, segs)


def step(amplitude: float, duration: float = 1.0, t_step: float = 0.1) -> Trajectory:
    """A step to ``amplitude`` [m] at ``t_step`` [s]."""
    t = np.array([0.0, t_step, t_step, duration])
    return Trajectory(t, np.array([0.0, 0.0, amplitude, amplitude]), "step", [(t_step, duration)])


def triangle(
    amplitude: float,
    period: float,
    duration: float,
    offset: float = 0.0,
    dt: float = 1e-3,
    floor: float | None = None,
) -> Trajectory:
    """A triangle from ``offset`` up to ``offset + amplitude`` [m] and back, ``period`` [s]:
    breakpoints at its corners, exact at any sample rate (``dt`` is kept for callers; unused).
    ``floor`` [m]: after the first rise, the troughs are there instead of at ``offset`` (a
    unipolar actuator's falling branch does not come back to where it started at rest)."""
    corners = np.arange(0.0, duration, period / 2)
    t = np.append(corners, duration) if corners.size == 0 or corners[-1] < duration else corners
    phase = (t / period) % 1.0
    tri = np.where(phase < 0.5, 2 * phase, 2 - 2 * phase)
    y = offset + amplitude * tri
    if floor is not None:
        later = t >= period / 2  # from the first peak on
        y[later] = floor + tri[later] * (offset + amplitude - floor)
    return Trajectory(t, y, "triangle")


def band_inputs(thresholds: ArrayLike, v_max: float, margin: float = 0.5) -> np.ndarray:
    """Inputs ``a_k`` [V] a ``margin`` of the way from ``r_k`` to ``r_{k+1}`` (``v_max`` after the
    last, and never beyond it): from rest, operators ``1..k`` are dragged at ``a_k`` and the others
    are not."""
    r = np.asarray(thresholds, float)
    return r + margin * (np.minimum(np.append(r[1:], v_max), v_max) - r)


def staircase(
    thresholds: ArrayLike,
    weights: ArrayLike,
    v_max: float,
    hold: float,
    upto: int | None = None,
    margin: float = 0.5,
) -> Trajectory:
    """The Procedure 2 staircase (Fig. 7): increasing levels, one more play operator active at each.

    Level ``k`` is the output that the PI model ``(thresholds, weights)`` gives from rest at the
    input ``a_k`` of ``band_inputs``, so a feedforward with these weights puts its input exactly in
    the band of ``k`` active operators. Rest, then levels ``1..upto`` (default all), ``hold`` each.
    """
    from hil.hysteresis import PrandtlIshlinskii

    r = np.asarray(thresholds, float)
    a = band_inputs(r, v_max, margin)[: upto or r.size]
    pi = PrandtlIshlinskii(r, weights)
    levels = pi.simulate(np.concatenate([[0.0], a]), state=np.zeros(r.size))[1:]
    return piecewise_constant(np.concatenate([[0.0], levels]), hold, name="staircase")


def demagnetise(amplitude: float, cycles: int, period: float, dt: float = 1e-3) -> Trajectory:
    """A sine of ``amplitude`` [m] decaying linearly to zero over ``cycles`` periods [s]: it wipes
    the actuator's hysteresis memory down to about ``amplitude / cycles``, close to the virgin state,
    so that an experiment starts where the feedforward's virgin initial state assumes."""
    t = np.arange(0.0, cycles * period + dt / 2, min(dt, period / 40))  # linear between: < 0.4 % off
    y = amplitude * (1 - t / t[-1]) * np.sin(2 * np.pi * t / period)
    y[-1] = 0.0
    return Trajectory(t, y, "demagnetise")


def demagnetised(traj: Trajectory, cycles: int, period: float, dt: float = 1e-3) -> Trajectory:
    """``traj`` after a ``demagnetise`` prefix of ``cycles`` periods [s] at the amplitude of
    ``traj``'s largest excursion, so that it starts from a known hysteresis state (``cycles = 0``:
    ``traj`` itself). The prefix's segments are none; ``traj``'s are shifted behind it."""
    if not cycles:
        return traj
    top = float(np.max(np.abs(traj.y)))
    return demagnetise(top, cycles, period, dt).then(traj)


def from_csv(path: str | Path) -> Trajectory:
    """A reference from a CSV file with columns ``t`` [s] and ``y_ref`` (or ``y``) [m], on its own
    time: a first ``t`` after 0 holds the first value from 0 until then (never shifted to 0)."""
    p = Path(path)
    try:
        with p.open(newline="", encoding="utf-8-sig") as f:  # a spreadsheet's BOM is no column
            rows = list(csv.DictReader(f))
    except OSError as exc:
        raise ValueError(f"{p}: cannot read trajectory ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{p}: not a CSV trajectory text file (binary, or not UTF-8 text)") from None
    if not rows:
        raise ValueError(f"{p}: empty trajectory file")
    col = "y_ref" if "y_ref" in rows[0] else "y" if "y" in rows[0] else None
    if "t" not in rows[0] or col is None:
        raise ValueError(f"{p}: trajectory needs columns 't' and 'y_ref' (or 'y')")
    try:
        t = np.array([float(r["t"]) for r in rows])
        y = np.array([float(r[col]) for r in rows])
    except (TypeError, ValueError):
        raise ValueError(f"{p}: non-numeric value in the trajectory") from None
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise ValueError(f"{p}: NaN or infinite value in the trajectory")
    if np.any(np.diff(t) <= 0):
        raise ValueError(f"{p}: time must be strictly increasing")
    if t[0] < 0:
        raise ValueError(f"{p}: the trajectory starts at t = {t[0]:g} s: its time must start at 0 or later")
    if t[0] > 0:  # held from 0: a run starts at 0, and a prefix (--demag) joins it there
        t, y = np.r_[0.0, t], np.r_[y[0], y]
    return Trajectory(t, y, p.name)


BUILT_IN = ("triangle", "staircase", "step")
TOP = 0.8  # the built-in references reach the model's output at this share of its highest input
FLOOR = 0.1  # a triangle's troughs: its falling branch this share of the input range above the lowest


def by_name(name: str, model: Model, duration: float) -> Trajectory:
    """The ``--trajectory`` option: ``triangle``, ``staircase``, ``step`` or a CSV file. The built-in
    ones stay within the model's input range (``Model.voltage_range``): the triangle's top is the
    output at ``TOP`` of its highest input from rest; its troughs are at 0, or where a unipolar
    range's falling branch still reaches (``FLOOR`` of the range above its lowest input)."""
    from hil.hysteresis import PrandtlIshlinskii

    lo, hi = model.voltage_range()
    pi = PrandtlIshlinskii(model.thresholds, model.weights)
    top, low = TOP * hi, lo + FLOOR * (hi - lo)
    _, stroke, trough = (float(v) for v in pi.simulate(np.array([0.0, top, low])))
    if name == "triangle":
        period = min(2.0, duration / 2) if duration > 0 else 2.0
        return triangle(stroke, period, duration, floor=trough if trough > 0 else None)
    if name == "step":
        return step(stroke / 2, duration)
    if name == "staircase":
        hold = max(duration / (2 * len(model.thresholds) + 1), 1e-3)
        upto = int(np.count_nonzero(np.asarray(model.thresholds) < hi))
        return staircase(model.thresholds, model.weights, hi, hold, upto=upto)
    if name.endswith(".csv") or Path(name).exists():
        return from_csv(name)
    raise ValueError(f"unknown trajectory {name!r}: use triangle, staircase, step or a CSV file")

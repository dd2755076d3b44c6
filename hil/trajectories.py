"""Reference trajectories ``y_ref(t)`` [m]: step, piecewise constant (Fig. 2), the Procedure 2
staircase (Fig. 7), triangles (Fig. 8), and a reference read from a CSV file.

Each is a plain ``Trajectory``: sample times [s] and values [m], evaluated by holding the last
sample (a sampled reference, as the loop sees it).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Trajectory:
    """A sampled reference; ``segments`` lists ``(t_start, t_end)`` of constant parts, if any."""

    t: np.ndarray
    y: np.ndarray
    name: str = "custom"
    segments: list[tuple[float, float]] = field(default_factory=list)

    @property
    def duration(self) -> float:
        return float(self.t[-1]) if self.t.size else 0.0

    def sample(self, dt: float, duration: float | None = None) -> np.ndarray:
        """Values at ``k dt`` for ``k = 0 .. duration/dt - 1`` (zero-order hold)."""
        d = self.duration if duration is None else duration
        n = max(1, int(round(d / dt)))
        tk = np.arange(n) * dt
        idx = np.clip(np.searchsorted(self.t, tk + 1e-12, side="right") - 1, 0, self.t.size - 1)
        return self.y[idx]

    def describe(self) -> dict:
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


def piecewise_constant(levels, hold: float, dt: float = 1e-4, name: str = "piecewise") -> Trajectory:
    """Levels [m] held ``hold`` seconds each (Fig. 2)."""
    levels = np.asarray(levels, float)
    if hold <= 0:
        raise ValueError("hold must be positive")
    t = np.arange(levels.size) * hold
    segs = [(float(a), float(a + hold)) for a in t]
    return Trajectory(np.append(t, levels.size * hold), np.append(levels, levels[-1]), name, segs)


def step(amplitude: float, duration: float = 1.0, t_step: float = 0.1) -> Trajectory:
    """A step to ``amplitude`` [m] at ``t_step`` [s]."""
    t = np.array([0.0, t_step, duration])
    return Trajectory(t, np.array([0.0, amplitude, amplitude]), "step", [(t_step, duration)])


def triangle(
    amplitude: float, period: float, duration: float, offset: float = 0.0, dt: float = 1e-3
) -> Trajectory:
    """A triangle from ``offset`` up to ``offset + amplitude`` [m] and back, ``period`` [s]."""
    t = np.arange(0.0, duration + dt / 2, dt)
    phase = (t / period) % 1.0
    tri = np.where(phase < 0.5, 2 * phase, 2 - 2 * phase)
    return Trajectory(t, offset + amplitude * tri, "triangle")


def staircase(thresholds, weights_guess, hold: float, margin: float = 0.5) -> Trajectory:
    """Procedure 2 staircase (Fig. 7): N increasing amplitudes, one more play operator active at
    each level.

    From rest, the input amplitude ``a_k`` lies between thresholds ``r_k`` and ``r_{k+1}`` (the
    ``margin`` fraction of the way), so operators 1..k are dragged and k+1..N are not. Each level is
    the output ``y = sum_{j<=k} w_j (a_k - r_j)`` of the guessed weights; the staircase goes up and
    returns to zero after each level so every section starts from the same state.
    """
    r = np.asarray(thresholds, float)
    w = np.asarray(weights_guess, float)
    N = r.size
    r_next = np.append(r[1:], 2 * r[-1] - r[-2] if N > 1 else r[0] + 1.0)
    amps = r + margin * (r_next - r)
    levels = [float(np.sum(w[: k + 1] * (a - r[: k + 1]))) for k, a in enumerate(amps)]
    t, y, segs = [0.0], [0.0], []
    now = hold
    for lvl in levels:
        t.append(now)
        y.append(lvl)
        segs.append((now, now + hold))
        now += hold
        t.append(now)
        y.append(0.0)
        now += hold
    t.append(now)
    y.append(0.0)
    return Trajectory(np.array(t), np.array(y), "staircase", segs)


def from_csv(path: str | Path) -> Trajectory:
    """A reference from a CSV file with columns ``t`` [s] and ``y_ref`` (or ``y``) [m]."""
    p = Path(path)
    try:
        with p.open(newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as exc:
        raise ValueError(f"{p}: cannot read trajectory ({exc.strerror})") from None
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
    return Trajectory(t - t[0], y, p.name)


def by_name(name: str, model, duration: float) -> Trajectory:
    """The ``--trajectory`` option: ``triangle``, ``staircase``, ``step`` or a CSV file."""
    from hil.hysteresis import PrandtlIshlinskii

    pi = PrandtlIshlinskii(model.thresholds, model.weights)
    stroke = float(pi.simulate(np.array([0.0, 0.8 * model.amplifier.v_max]))[-1])
    if name == "triangle":
        return triangle(stroke, min(2.0, duration / 2) if duration > 0 else 2.0, duration)
    if name == "step":
        return step(stroke / 2, duration)
    if name == "staircase":
        hold = max(duration / (2 * len(model.thresholds) + 1), 1e-3)
        return staircase(model.thresholds, model.weights, hold)
    if name.endswith(".csv") or Path(name).exists():
        return from_csv(name)
    raise ValueError(f"unknown trajectory {name!r}: use triangle, staircase, step or a CSV file")

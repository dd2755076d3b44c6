"""Trajectories of two axes at once, for XY stages: a raster scan (the scanning-probe use: x lines,
y steps between them) and a Lissajous figure (a circle when both frequencies are equal). Each
returns one ``Trajectory`` per axis, positions [m] between ``lo`` and ``hi`` of each axis."""

from __future__ import annotations

import numpy as np

from hil.trajectories import Trajectory

PLANAR = ("raster", "lissajous", "circle")


def raster(
    x: tuple[float, float], y: tuple[float, float], line_time: float, duration: float, step_share: float = 0.1
) -> tuple[Trajectory, Trajectory]:
    """Lines along x (forward, then back, each ``line_time`` [s]) and a step in y after each line,
    ramped over ``step_share`` of a line while x rests at its end; as many lines as ``duration`` holds,
    y from ``y[0]`` to ``y[1]``."""
    if not line_time > 0 or not duration > 0:
        raise ValueError(f"a raster needs line_time and duration > 0, got {line_time}, {duration}")
    if not 0 < step_share < 1:
        raise ValueError(f"step_share must be in (0, 1), got {step_share}")
    lines = max(1, int(duration // line_time))
    ramp = step_share * line_time
    move = line_time - ramp
    tx, vx, ty, vy = [0.0], [x[0]], [0.0], [y[0]]
    levels = np.linspace(y[0], y[1], lines) if lines > 1 else np.array([y[0]])
    t = 0.0
    for i in range(lines):
        end = x[1] if i % 2 == 0 else x[0]
        t += move
        tx.append(t)
        vx.append(end)
        ty.append(t)
        vy.append(levels[i])
        t += ramp  # x rests at the line's end while y steps to the next line
        tx.append(t)
        vx.append(end)
        ty.append(t)
        vy.append(levels[min(i + 1, lines - 1)])
    return (
        Trajectory(np.array(tx), np.array(vx), "raster"),
        Trajectory(np.array(ty), np.array(vy), "raster"),
    )


def lissajous(
    x: tuple[float, float], y: tuple[float, float], fx: float, fy: float, duration: float, dt: float = 1e-3
) -> tuple[Trajectory, Trajectory]:
    """``x = mx - ax cos(2 pi fx t)``, ``y = my + ay sin(2 pi fy t)`` over the axes' spans (equal
    frequencies: an ellipse, a circle on equal spans). The figure starts at its leftmost point
    (x at its low end, y mid-span); a lead-in of a quarter period of ``fy`` brings y there from its
    low end (a half cosine) while x rests, so neither axis starts with a jump from rest."""
    if not (fx > 0 and fy > 0 and duration > 0):
        raise ValueError(f"a Lissajous figure needs fx, fy and duration > 0, got {fx}, {fy}, {duration}")
    mx, ax = (x[0] + x[1]) / 2, (x[1] - x[0]) / 2
    my, ay = (y[0] + y[1]) / 2, (y[1] - y[0]) / 2
    lead = min(0.25 / fy, duration / 4)
    t = np.arange(0.0, duration + dt / 2, dt)
    s = t - lead
    ease = 0.5 * (1 - np.cos(np.pi * np.clip(t / lead, 0.0, 1.0)))
    px = np.where(s < 0, x[0], mx - ax * np.cos(2 * np.pi * fx * s))
    py = np.where(s < 0, y[0] + (my - y[0]) * ease, my + ay * np.sin(2 * np.pi * fy * s))
    return Trajectory(t, px, "lissajous"), Trajectory(t, py, "lissajous")


def lead_in(tr: Trajectory, lead: float = 0.25, dt: float = 1e-3) -> Trajectory:
    """``tr`` after a half-cosine of ``lead`` [s] from rest at 0 to where it starts (held at 0 when
    it starts there: every axis of a path is led in alike): a path over a unipolar axis's reach
    starts above 0, where the loop does not."""
    t = np.arange(0.0, lead, dt)
    ease = 0.5 * (1 - np.cos(np.pi * t / lead))
    return Trajectory(np.r_[t, tr.t + lead], np.r_[tr.y[0] * ease, tr.y], tr.name)


def planar(
    name: str, x: tuple[float, float], y: tuple[float, float], duration: float
) -> tuple[Trajectory, Trajectory]:
    """The ``--trajectory`` of a stage: ``raster`` (lines of 0.5 s), ``lissajous`` (1 and 1.5 Hz) or
    ``circle`` (1 Hz on both)."""
    if name == "raster":
        return raster(x, y, line_time=min(0.5, duration / 2), duration=duration)
    if name == "lissajous":
        return lissajous(x, y, 1.0, 1.5, duration)
    if name == "circle":
        return lissajous(x, y, 1.0, 1.0, duration)
    raise ValueError(f"unknown trajectory of two axes {name!r}: use {', '.join(PLANAR)}")

"""Iterative learning control over CAN for a trajectory that repeats (``hil learn``).

The learnt signal is a voltage ``du`` per tick added to the model's feedforward (the PI inverse,
or the augmented one): ``u_ff = FF(y_ref) + du``. After iteration ``j``, with its recorded
tracking error ``e_j`` and feedback output ``u_fb_j``,

``du_{j+1} = Q(du_j + u_fb_j + gain * L e_j / slope)``

- ``u_fb_j``: what the feedback had to add is moved into the feedforward (the feedback controller
  as the learning operator: the error contracts by the sensitivity ``S`` per iteration where the
  feedback is strong);
- ``L e``: P-type, ``e`` read ``1 + lead`` ticks ahead (the loop's own tick and the rig's delay
  the model lacks; ``lead=None`` estimates it from the first run, ``estimate_lead``), or
  model-based, the stable inverse of the model's ``dynamics`` and ``delay``
  (``hil.compensation.linear``; the feedforward then inverts the PI alone); ``slope`` [m/V] the
  model's mean PI gain over the stroke: the error in volts;
- ``Q``: a zero-phase low-pass at ``q_hz`` against the noise and the modes learning must not excite.

Each iteration is one recorded experiment, run like a tuning step (``hil.tuning_runner.Runner``:
``OUT/experiments/``, ``OUT/tuning.json`` after each). What it learns belongs to this trajectory:
``du`` is a function of time, not of the reference.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.signal import butter, sosfiltfilt

from hil.errors import BadInput
from hil.model import Model
from hil.trajectories import Trajectory

__all__ = ["LearntFeedforward", "ILCResult", "learn", "check_settings"]

KINDS = ("p", "model")


class LearntFeedforward:
    """A feedforward plus a learnt voltage ``du`` [V] per tick of the run (0 beyond it). Keeps the
    base's preview, priming, measurement correction and saturation count."""

    def __init__(self, base: Any, du: np.ndarray) -> None:
        self.base = base
        self.du = np.asarray(du, float).ravel()
        self.preview = int(getattr(base, "preview", 0))
        self.correct_measurement = getattr(base, "correct_measurement", None)
        self._k = 0  # ticks stepped

    def prime(self, y_ref: np.ndarray) -> None:
        """The base's priming with the reference's start."""
        prime = getattr(self.base, "prime", None)
        if prime is not None:
            prime(y_ref)

    def step(self, y_d: float) -> float:
        """``u_ff`` [V]: the base's for ``y_d`` [m], plus this tick's learnt voltage."""
        k = self._k
        self._k = k + 1
        du = self.du
        return float(self.base.step(y_d)) + (float(du[k]) if k < du.size else 0.0)

    @property
    def saturated(self) -> int:
        """The base's saturated samples."""
        inv = getattr(self.base, "inverse", self.base)
        return int(getattr(inv, "saturated", 0))

    def describe(self) -> dict[str, Any]:
        """The base's description, and the learnt signal's size."""
        du = self.du
        return {
            "kind": "learnt",
            "base": self.base.describe(),
            "learnt_rms_v": float(np.sqrt(np.mean(du**2))) if du.size else 0.0,
            "learnt_max_v": float(np.max(np.abs(du))) if du.size else 0.0,
        }


@dataclass
class ILCResult:
    """What ``learn`` did: per iteration (0: before any learning) the RMS and max error [m] over the
    fresh ticks and its recording; the learnt voltage ``du`` [V] per tick; the figure."""

    rms: list[float] = field(default_factory=list)
    max_abs: list[float] = field(default_factory=list)
    records: list[str] = field(default_factory=list)
    # ticks whose command was clipped at the amplifier's range, per iteration (the learnt voltage
    # asking for more than the amplifier gives)
    clipped: list[int] = field(default_factory=list)
    correction: np.ndarray = field(default_factory=lambda: np.empty(0))
    settings: dict[str, Any] = field(default_factory=dict)
    plot: str | None = None

    def as_dict(self) -> dict[str, Any]:
        """The figures for ``--json``."""
        return {
            "iterations": len(self.rms) - 1,
            "rms_error_m": self.rms,
            "max_abs_error_m": self.max_abs,
            "records": self.records,
            "clipped": self.clipped,
            "learnt_rms_v": float(np.sqrt(np.mean(self.correction**2))) if self.correction.size else 0.0,
            "settings": self.settings,
            "plot": self.plot,
        }


def check_settings(
    iterations: int,
    gain: float,
    lead: int,
    q_hz: float,
    rate: float,
    kind: str,
    duration: float | None = None,
) -> None:
    """Refuse settings that cannot learn: ``BadInput`` naming the value. ``duration`` [s]: one
    iteration's, which the Q filter's cut-off period must fit in (below, Q keeps the mean alone)."""
    if not isinstance(iterations, int) or iterations < 1 or iterations > 1000:
        raise BadInput(f"--iterations must be 1 to 1000, got {iterations!r}")
    if not 0 < gain <= 2:
        raise BadInput(f"--gain must be in (0, 2] (above 2 a P-type update diverges), got {gain!r}")
    if lead < 0 or lead > rate:
        raise BadInput(f"--lead must be 0 to {rate:g} ticks, got {lead!r}")
    if not 0 < q_hz < rate / 2:
        raise BadInput(f"--q-hz must be in (0, {rate / 2:g}) Hz (below the loop's Nyquist), got {q_hz!r}")
    if duration is not None and q_hz * duration < 1.0:
        raise BadInput(
            f"--q-hz must be at least 1 / the iteration's duration ({1.0 / duration:.3g} Hz for "
            f"{duration:g} s): a cut-off whose period does not fit in one iteration learns nothing "
            f"but the mean, got {q_hz!r}"
        )
    if kind not in KINDS:
        raise BadInput(f"--kind must be one of {', '.join(KINDS)}, got {kind!r}")


def q_filter(x: np.ndarray, q_hz: float, rate: float) -> np.ndarray:
    """The zero-phase low-pass ``Q`` (a second-order Butterworth forwards and backwards)."""
    if x.size < 16:
        return x.copy()
    sos = butter(2, q_hz / (rate / 2), output="sos")  # second-order sections: sound at low cut-offs
    # the padding of the transfer-function form it replaced (3 x its 3 coefficients), kept
    out: np.ndarray = sosfiltfilt(sos, x, padlen=min(9, x.size - 1))
    return out


def learn(
    model: Model,
    trajectory: Trajectory,
    out: str | Path,
    *,
    iterations: int = 10,
    gain: float = 0.5,
    lead: int | None = None,
    q_hz: float = 100.0,
    kind: str = "p",
    rate: float | None = None,
    bus: Any = None,
    sim_model: Model | None = None,
    progress: bool = True,
    seed: int = 0,
    log: bool = False,
    callback: Any = None,
) -> ILCResult:
    """``iterations`` learning steps over CAN, each a recorded experiment in ``out``; returns the
    figures per iteration and the learnt correction. ``callback(j, rms, max)`` after each."""
    from hil.compensation.linear import LinearInverse
    from hil.experiment import make_feedforward
    from hil.tuning_runner import Runner, TuningStep

    rate = float(rate if rate is not None else model.controller.rate)
    dt = 1.0 / rate
    n = trajectory.sample(dt).size
    check_settings(iterations, gain, 0 if lead is None else lead, q_hz, rate, kind, n * dt)
    inverse = LinearInverse.identity()
    if kind == "model":  # the model's linear part is the learning's; the rest stays in the feedforward
        from hil.compensation import PARTS, AugmentedFeedforward

        parts = tuple(p for p in ("dynamics", "delay") if p in model.effects)
        if parts:
            inverse = AugmentedFeedforward(model, dt, parts=parts).out_inverse
        # the base keeps every other part of an augmented model (creep, asymmetry, the amplifier's
        # inverse, the encoder's correction): only the linear part the learning inverts leaves it
        base_parts: tuple[str, ...] | None = tuple(p for p in PARTS if p not in parts) if parts else None
    else:
        base_parts = None
    runner = Runner(
        model, out, bus=bus, sim_model=sim_model, rate=rate, progress=progress, seed=seed, kind="ilc", log=log
    )
    res = ILCResult(
        settings={
            "iterations": iterations,
            "gain": gain,
            "lead": lead,
            "q_hz": q_hz,
            "kind": kind,
            "rate_hz": rate,
        }
    )
    du = np.zeros(n)
    traj = runner.with_demag(trajectory, 0.0)
    prefix = traj.sample(dt).size - n  # the demagnetising prefix's ticks (a real rig): no learning there
    from hil.formats import load_recording
    from hil.hysteresis import PrandtlIshlinskii

    reach = 0.8 * model.amplifier.v_max
    slope = (
        float(PrandtlIshlinskii(model.thresholds, model.weights).simulate(np.array([0.0, reach]))[-1]) / reach
    )
    try:
        for j in range(iterations + 1):
            base = make_feedforward(model, dt=dt, parts=base_parts)
            ff = LearntFeedforward(base, np.concatenate([np.zeros(prefix), du]))
            _, e, rec = runner(traj, ff, model.controller, "iteration", float(j))
            e = e[prefix:]
            good = np.isfinite(e)
            rms = float(np.sqrt(np.mean(e[good] ** 2))) if good.any() else float("nan")
            mx = float(np.max(np.abs(e[good]))) if good.any() else float("nan")
            res.rms.append(rms)
            res.max_abs.append(mx)
            res.records.append(rec)
            recording = load_recording(rec)
            res.clipped.append(int(recording.meta.get("statistics", {}).get("clipped", 0) or 0))
            runner.record(TuningStep(j, "iteration", float(j), [rms, mx], rms, rec), e)
            if callback is not None:
                callback(j, rms, mx)
            if j == iterations:
                break
            e = np.where(good, e, 0.0)
            u_fb = np.nan_to_num(recording["u_fb"][prefix:][:n])
            if lead is None:  # from the first run: the rig's delay beyond the loop's tick
                lead = estimate_lead(recording["u_ff"][prefix:], recording["y"][prefix:])
                res.settings["lead"] = lead
                res.settings["lead_estimated"] = True
            shift = 1 + lead
            le = np.concatenate([e[shift:], np.full(min(shift, n), e[-1])])
            if kind == "model":
                le = inverse.apply(le)
            du = q_filter(du + u_fb + gain * le / slope, q_hz, rate)
    finally:
        res.correction = du  # what was learnt so far, also when the run is stopped
        runner.save(ilc=res.as_dict())
        runner.close()
    res.plot = str(plot_rms(Path(out) / "ilc_rms.png", res.rms))
    runner.save(ilc=res.as_dict())
    return res


def estimate_lead(u_ff: np.ndarray, y: np.ndarray, most: int = 50) -> int:
    """The ticks by which the position answers the feedforward beyond the loop's own one: the peak
    of the cross-correlation of their second differences (the reversals' kinks), minus one (the
    feedforward's, not the command's: the feedback's answer to the noise would correlate at 0)."""
    d2u = np.diff(np.nan_to_num(u_ff), 2)
    d2y = np.diff(np.nan_to_num(y), 2)
    n = min(d2u.size, d2y.size)
    if n <= most:
        return 0
    xc = [float(np.dot(d2u[: n - k], d2y[k:n])) for k in range(most + 1)]
    return max(0, int(np.argmax(xc)) - 1)


def plot_rms(path: Path, rms: list[float]) -> Path:
    """The figure of the RMS error per iteration (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.semilogy(range(len(rms)), np.asarray(rms) * 1e9, "o-")
    ax.set_xlabel("iteration (0: before learning)")
    ax.set_ylabel("RMS tracking error [nm]")
    ax.set_title("iterative learning control")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path

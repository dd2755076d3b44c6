"""The diagnosis of a stage: the coupling first (a named effect with its held-out figure), then
each axis diagnosed on the voltage it sees (its own plus the others' shares)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hil.coupling import identify_coupling
from hil.errors import BadInput
from hil.hysteresis import PrandtlIshlinskii
from hil.recording import Recording
from hil.stage import Stage

FIT_SHARE = 0.7  # the coupling is fitted on the first 70 % of the ticks, reported on the rest


@dataclass
class StageDiagnosis:
    """The coupling (``matrix`` [-], fitted on the first ``FIT_SHARE`` of the run) with each axis's
    RMS [m] of the PI residual on the rest without and with it; each axis's diagnosis of the
    voltage it sees."""

    coupling: np.ndarray
    report: dict[str, dict[str, float]]
    axes: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "coupling": {"matrix": self.coupling.tolist(), "report": self.report},
            "axes": {a: d.to_json() for a, d in self.axes.items()},
        }


def coupled_input(
    stage: Stage, recordings: dict[str, Recording], coupling: np.ndarray
) -> dict[str, Recording]:
    """Each axis's recording with ``u`` the voltage its actuator sees: ``u_i + sum_j C_ij u_j``."""
    names = stage.names
    U = np.column_stack([recordings[a].u for a in names])
    out = {}
    for i, a in enumerate(names):
        r = recordings[a]
        cols = dict(r.columns)
        cols["u"] = U[:, i] + U @ coupling[i]  # the diagonal is 0
        out[a] = Recording(
            cols,
            dict(r.meta),
            r.source,
            [*r.notes, f"{r.source}: u with the coupling of the other axes added"],
        )
    return out


def diagnose_stage(stage: Stage, recordings: dict[str, Recording], **kw: Any) -> StageDiagnosis:
    """The coupling of ``stage`` from ``recordings`` (one run, every axis), judged on the ticks it
    was not fitted on; then each axis diagnosed (``hil.diagnose.diagnose``, ``kw``) on the voltage
    it sees."""
    from hil.diagnose import diagnose

    names = stage.names
    k = min(r.u.size for r in recordings.values())
    cut = int(FIT_SHARE * k)
    if cut < 100 or k - cut < 100:
        raise BadInput(f"{k} ticks: too few to fit a coupling on {FIT_SHARE:.0%} and report on the rest")
    head = {
        a: Recording({c: v[:cut] for c, v in r.columns.items()}, dict(r.meta), r.source)
        for a, r in recordings.items()
    }
    C = identify_coupling(stage, head)
    report: dict[str, dict[str, float]] = {}
    seen = coupled_input(stage, recordings, C)
    for a in names:
        m = stage.axes[a]
        pi = PrandtlIshlinskii(m.thresholds, m.weights)
        r = recordings[a]
        lag = int(r.meta.get("y_lag_samples", 1))
        fresh = r.columns.get("fresh")
        keep = np.ones(r.u.size - lag, bool) if fresh is None else fresh[lag:] > 0.5
        keep[: max(0, cut - lag)] = False
        before, after = _pi_rms(pi, r.u, r.y, lag, keep), _pi_rms(pi, seen[a].u, r.y, lag, keep)
        report[a] = {
            "rms_before_m": before,
            "rms_after_m": after,
            "shrink": 1.0 - after / before if before > 0 else 0.0,
        }
    axes = {a: diagnose(seen[a], stage.axes[a], **kw) for a in names}
    return StageDiagnosis(C, report, axes)


def _pi_rms(pi: PrandtlIshlinskii, u: np.ndarray, y: np.ndarray, lag: int, keep: np.ndarray) -> float:
    """RMS [m] over ``keep`` of the PI of ``u`` against ``y`` answering it ``lag`` ticks later."""
    e = (pi.simulate(u[: u.size - lag]) - y[lag:])[keep]
    return float(np.sqrt(np.mean(e * e))) if e.size else 0.0

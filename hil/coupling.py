"""The coupling of a stage's axes, identified from one run's recordings of every axis.

The stage's model (``hil.stage``): axis i's actuator sees ``v_i + sum_j C_ij v_j``. With each
axis's PI model known, row i of ``C`` is the least-squares fit of axis i's measured position to
``PI_i(u_i + sum_j C_ij u_j)`` over its fresh samples (the voltages as commanded, one tick before
the position that answers them); a few Gauss-Newton steps from 0 (``scipy.optimize.least_squares``).
A run whose feedforward compensated the coupling still shows it: the commanded voltages hold the
inverse, the positions the stage's own response. The axes must move apart for a row to be told from
the axis's own weights (a trajectory of one shape on every axis is refused: it cannot)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from hil.errors import BadInput
from hil.hysteresis import PrandtlIshlinskii
from hil.recording import Recording
from hil.stage import COUPLING_MAX, Stage

SAME_SHAPE = 0.99  # |correlation| of two axes' voltages above which their coupling is not identifiable


def identify_coupling(stage: Stage, recordings: dict[str, Recording]) -> np.ndarray:
    """The N x N coupling matrix [-] (the diagonal 0) of ``stage`` from ``recordings`` of every
    axis (one run: the same ticks), each axis's own model as the stage's file has it."""
    names = stage.names
    missing = [a for a in names if a not in recordings]
    if missing:
        raise BadInput(f"no recording of axis {', '.join(missing)} (the stage has {', '.join(names)})")
    n = {a: recordings[a].u.size for a in names}
    if len(set(n.values())) != 1:
        raise BadInput(f"the axes' recordings differ in length ({n}): one run's recordings are needed")
    k = next(iter(n.values()))
    if k < 100:
        raise BadInput(f"{k} samples: too few to identify a coupling")
    U = np.column_stack([recordings[a].u for a in names])
    moving = U.std(axis=0) > 0
    C = np.zeros((len(names), len(names)))
    for i, a in enumerate(names):
        # an axis held still couples nothing in: its shares cannot be seen, and stay 0
        others = [j for j in range(len(names)) if j != i and moving[j]]
        for j in others:
            c_ij = float(np.corrcoef(U[:, i], U[:, j])[0, 1]) if moving[i] else 0.0
            if abs(c_ij) > SAME_SHAPE:
                raise BadInput(
                    f"axes {a} and {names[j]} were driven alike (their voltages correlate at "
                    f"{c_ij:.3f}): their coupling cannot be told from their weights; record a "
                    "run where they move apart (--trajectory raster or lissajous)"
                )
        m = stage.axes[a]
        pi = PrandtlIshlinskii(m.thresholds, m.weights)
        rec = recordings[a]
        lag = int(rec.meta.get("y_lag_samples", 1))
        y = rec.y[lag:]
        fresh = rec.columns.get("fresh")
        keep = np.ones(y.size, bool) if fresh is None else fresh[lag:] > 0.5
        ui = U[: k - lag, i]
        Uo = U[: k - lag, others]

        def resid(x: np.ndarray, ui=ui, Uo=Uo, pi=pi, y=y, keep=keep) -> np.ndarray:
            return (pi.simulate(ui + Uo @ x) - y)[keep] * 1e9  # nm: a well-scaled residual

        if not others:
            continue
        sol = least_squares(resid, np.zeros(len(others)), diff_step=1e-4, x_scale=0.01)
        C[i, others] = sol.x
    worst = float(np.max(np.abs(C)))
    if worst > COUPLING_MAX:
        raise BadInput(
            f"a coupling of {worst:.3g} identified: beyond any stage's cross-talk ({COUPLING_MAX:g}); "
            "are the recordings of one run, and the stage's file its axes' models?"
        )
    return C

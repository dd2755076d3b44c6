"""Classical PI identification (Kuhnen, the paper's ref. [9]): the baseline Procedure 2 competes with.

Non-negative least squares of the weights on a recording ``(u, y)``: ``y ~ X w + y_0`` with ``X``
the play outputs of ``u`` for the thresholds, ``w >= 0`` (``w_1`` kept above a ten-thousandth of the
data's mean slope, so the model stays invertible: Theorem 6 needs ``w_1 > 0``) and a free offset
``y_0`` [m] (a position offset of the sensor). Thresholds default to ``N`` equidistant over
``[0, (max u - min u) / 2)``, which is ``[0, v_max)`` for the paper's symmetric input; their first
is 0 (Assumption 5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import lsq_linear

from hil.errors import BadInput
from hil.hysteresis import PrandtlIshlinskii, check_thresholds

MAX_ABS_U = 1e4  # V: beyond any piezo amplifier
MAX_ABS_Y = 1.0  # m: beyond any piezo stroke


@dataclass
class Identification:
    thresholds: list[float]
    weights: list[float]
    offset: float  # [m]
    fit_rms: float  # [m], on the training part
    heldout_rms: float | None  # [m], on the held-out part (None without one)
    train_samples: int
    heldout_samples: int
    y_span: float  # [m], peak-to-peak of the measured position
    lag_samples: int = 0  # y[k] was paired with u[k - lag_samples]
    # the play state at the recording's start [V] when it was not the virgin one (an earlier run
    # left it), and the number of the earlier run's dominant extremes (``hil.diagnose.state``)
    start_state: list[float] | None = None
    start_state_extremes: int = 0

    def to_model(self, amplifier, base=None, source: str = ""):
        """A model file for these weights: ``amplifier``, the encoder from ``base`` (a ``Model``)
        if given, and its controller (else the default's) with the gains scaled to this actuator's
        total weight; the fit figures go to its ``[identification]`` notes."""
        from dataclasses import replace

        from hil.model import Controller, Model, load_model

        ref = base if base is not None else load_model()
        # the feedback's gains scaled by the base's total weight over this one's: the same loop
        # crossover (beta times the PI's largest slope, the sum of its weights) on this actuator;
        # the base's gains on a stage 100 times stiffer per volt would make the loop unstable
        w_ref, w_new = float(np.sum(ref.weights)), float(np.sum(self.weights))
        c = ref.controller if base is not None else Controller()
        g = w_ref / w_new if w_new > 0 and w_ref > 0 else 1.0
        controller = replace(c, beta=c.beta * g, kp=c.kp * g, ki=c.ki * g)
        notes = {
            "identification": {
                "method": "nnls (Kuhnen)",
                "source": source,
                "offset": self.offset,
                "fit_rms": self.fit_rms,
                "heldout_rms": self.heldout_rms,
                "feedback_gain_scale": g,
                "lag_samples": self.lag_samples,
                **({"start_state": self.start_state} if self.start_state is not None else {}),
            }
        }
        model = Model(self.thresholds, self.weights, amplifier=amplifier, controller=controller)
        model = replace(model, notes=notes, source=source)
        return replace(model, encoder=base.encoder) if base is not None else model

    def summary(self) -> dict:
        d = dict(self.__dict__)
        d["fit_rms_pct_of_span"] = 100 * self.fit_rms / self.y_span if self.y_span else None
        d["heldout_rms_pct_of_span"] = (
            100 * self.heldout_rms / self.y_span if self.heldout_rms is not None and self.y_span else None
        )
        return d


def default_thresholds(u: np.ndarray, n: int) -> list[float]:
    """``N`` thresholds equidistant over ``[0, (max u - min u) / 2)``."""
    if n < 1:
        raise BadInput(f"--n must be at least 1, got {n}")
    half = 0.5 * float(np.max(u) - np.min(u))
    if half <= 0:
        raise BadInput("the input is constant: nothing to identify")
    return [half * j / n for j in range(n)]


def identify(
    u,
    y,
    n_thresholds: int = 4,
    thresholds=None,
    train_fraction: float = 0.7,
    measured=None,
    lag: int = 0,
    start_state: bool = True,
    v_range: tuple[float, float] | None = None,
) -> Identification:
    """Fit weights and offset on the first ``train_fraction`` of the record, score on the rest.

    The play states run over the whole record, so the held-out part continues the memory of the
    training part, as a feedforward in use would. They start in the paper's virgin state, or, with
    ``start_state``, in the state an earlier run left when that pays on the training part
    (``_start_state``; the amplifier's range ``v_range`` [V] bounds it, default the input's): a rig
    not demagnetised since keeps that run's mark on the plays the input never spans twice, and the
    weights fitted from the virgin state take it up (SmartHysteresis: 1214 nm held out, 128 nm
    with the state). ``measured``
    (optional, boolean per sample: a recording's ``fresh`` column) leaves out the samples whose
    ``y`` was held, not measured, from the fit and the score. ``lag`` [samples]: ``y[k]`` answers
    ``u[k - lag]`` (a loop recording's ``y_lag_samples``, 1): the pairs fitted.
    """
    u = np.asarray(u, float)
    y = np.asarray(y, float)
    if u.shape != y.shape or u.ndim != 1 or u.size < 10:
        raise BadInput("identification needs matching 1-D u and y with at least 10 samples")
    lag = int(lag)
    if not 0 <= lag <= u.size - 10:
        raise BadInput(
            f"the lag of y behind u (--lag, y_lag_samples) must be 0..{u.size - 10} samples, got {lag}"
        )
    if lag:
        u, y = u[:-lag], y[lag:]
        measured = None if measured is None else np.asarray(measured)[lag:]
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
        raise BadInput("u or y contains NaN or infinite samples")
    if np.max(np.abs(u)) > MAX_ABS_U or np.max(np.abs(y)) > MAX_ABS_Y:
        raise BadInput(
            f"|u| up to {np.max(np.abs(u)):.3g} V, |y| up to {np.max(np.abs(y)):.3g} m: beyond "
            f"{MAX_ABS_U:g} V or {MAX_ABS_Y:g} m, not a piezo recording in SI units"
        )
    if not np.ptp(y) > 0:
        raise BadInput("the measured position y is constant: nothing to identify")
    if not 0 < train_fraction <= 1:
        raise BadInput(f"--train-fraction must be in (0, 1], got {train_fraction}")
    r = default_thresholds(u, n_thresholds) if thresholds is None else list(thresholds)
    try:
        r_arr, _ = check_thresholds(r, np.ones(len(r)))
    except ValueError as exc:
        raise BadInput(f"--thresholds: {exc}") from None
    if r_arr[0] != 0:
        raise BadInput(f"--thresholds: the first must be 0 (Assumption 5), got {r_arr[0]:g}")
    pi = PrandtlIshlinskii(r_arr, np.ones(r_arr.size))
    u_all = u
    keep = None
    if measured is not None:
        keep = np.asarray(measured, bool)
        if keep.shape != u.shape:
            raise BadInput("the measured-sample mask must match u")
        if np.count_nonzero(keep) < 10:
            raise BadInput("fewer than 10 measured (fresh) samples: nothing to identify")

    def plays(z: np.ndarray | None) -> np.ndarray:
        """The play columns from start state ``z`` (None: virgin), measured rows only."""
        X = pi.plays(u_all, z)
        return X if keep is None else X[keep]

    X = plays(None)
    if keep is not None:
        y, u = y[keep], u[keep]
    n_train = max(int(round(train_fraction * u.size)), 2)
    w_floor = 1e-4 * np.ptp(y) / np.ptp(u) if np.ptp(u) > 0 else 0.0
    sol = _nnls(X, y, np.arange(n_train), w_floor)
    state, order = None, 0
    if start_state and n_train >= 40:
        lo, hi = v_range if v_range is not None else (float(np.min(u_all)), float(np.max(u_all)))
        state, order = _start_state(plays, X, y, n_train, sol, float(u_all[0]), r_arr, lo, hi, w_floor)
        if state is not None:
            X = plays(state)
            sol = _nnls(X, y, np.arange(n_train), w_floor)
    w = sol[: r_arr.size]
    offset = float(sol[-1])
    pred = X @ w + offset
    fit = float(np.sqrt(np.mean((pred[:n_train] - y[:n_train]) ** 2)))
    held = None
    if n_train < u.size:
        held = float(np.sqrt(np.mean((pred[n_train:] - y[n_train:]) ** 2)))
    return Identification(
        thresholds=r_arr.tolist(),
        weights=w.tolist(),
        offset=offset,
        fit_rms=fit,
        heldout_rms=held,
        train_samples=n_train,
        heldout_samples=u.size - n_train,
        y_span=float(np.ptp(y)),
        lag_samples=lag,
        start_state=None if state is None else [float(x) for x in state],
        start_state_extremes=order,
    )


def _nnls(X: np.ndarray, y: np.ndarray, rows: np.ndarray, w_floor: float) -> np.ndarray:
    """Weights ``>= 0`` (the first at least ``w_floor``) and a free offset, least squares on
    ``rows``."""
    A = np.column_stack([X[rows], np.ones(rows.size)])
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    lb = np.zeros(A.shape[1])
    lb[-1] = -np.inf
    lb[0] = w_floor * scale[0]
    return lsq_linear(A / scale, y[rows], bounds=(lb, np.inf), method="bvls").x / scale


def _start_state(plays, X0, y, n_train, sol, v0, r, v_min, v_max, w_floor) -> tuple[np.ndarray | None, int]:
    """The play state at the recording's start (``hil.diagnose.state``) and its order (0: virgin):
    each state judged with the weights refitted for it; fitted on the training part less four
    interleaved select blocks (a quarter of it), each order kept when it pays on those blocks,
    then the order kept refitted on the whole training part."""
    from hil.diagnose.state import choose, estimate_states
    from hil.diagnose.where import noise_floor

    train = np.arange(n_train)
    sel = np.zeros(n_train, bool)
    length = max(1, n_train // 16)
    for b in range(4):
        start = int(round((b + 0.5) * n_train / 4 - length / 2))
        sel[max(0, start) : start + length] = True
    fit, judge = train[~sel], train[sel]

    def cost_for(rows: np.ndarray):
        def cost(z: np.ndarray) -> float:  # the weights refitted for each state
            X = plays(z)
            sol = _nnls(X, y, rows, w_floor)
            e = y[rows] - X[rows] @ sol[:-1] - sol[-1]
            return float(e @ e)

        return cost

    def resid(z: np.ndarray) -> np.ndarray:
        X = plays(z)
        s = _nnls(X, y, fit, w_floor)
        return y[judge] - X[judge] @ s[:-1] - s[-1]

    floor = noise_floor(y[train] - X0[train] @ sol[:-1] - sol[-1], 1.0, 0.0)
    k, _ = choose(estimate_states(cost_for(fit), v0, r, v_min, v_max), resid, floor, 0.05)
    if k == 0:
        return None, 0
    # the state of that order refitted on the whole training part
    return estimate_states(cost_for(train), v0, r, v_min, v_max)[k], k

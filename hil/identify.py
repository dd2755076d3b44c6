"""Classical PI identification (Kuhnen, the paper's ref. [9]): the baseline Procedure 2 competes with.

Non-negative least squares of the weights on a recording ``(u, y)``: ``y ~ X w + y_0`` with ``X``
the play outputs of ``u`` for the thresholds, ``w >= 0`` (``w_1`` kept above a ten-thousandth of the
data's mean slope, so the model stays invertible: Theorem 6 needs ``w_1 > 0``) and a free offset
``y_0`` [m] (a position offset of the sensor). Thresholds default to ``N`` equidistant over the
input, ``[0, max |u|)``, which is ``[0, v_max)`` for the paper's symmetric input, or for a
unipolar input over its loops, ``[0, (max u - min u) / 2)``, when that fits better
(``_choose_grid``); their first is 0 (Assumption 5).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import lsq_linear
from threadpoolctl import threadpool_limits

from hil.errors import BadInput
from hil.hysteresis import PrandtlIshlinskii, check_thresholds
from hil.validate import MAX_STROKE_M

MAX_ABS_U = 1e4  # V: beyond any piezo amplifier
MAX_ABS_Y = MAX_STROKE_M  # m: beyond any piezo stroke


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
    notes: list[str] = field(default_factory=list)  # what the fit could not do (one line each)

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
    """``N`` thresholds equidistant over ``[0, max |u|)``: the whole input from the virgin state
    (every play at 0), so each play's threshold is one the input reaches. For the paper's
    symmetric input that is ``[0, v_max)``; for a unipolar one (0 to 200 V) it is ``[0, 200)``, not
    half of it: a grid over ``[0, 100)`` has no play for the virgin rise above 100 V, and the
    start state was bent to take it up ("not in the virgin state" on a fresh recording)."""
    if n < 1:
        raise BadInput(f"--n must be at least 1, got {n}")
    if not float(np.max(u) - np.min(u)) > 0:
        raise BadInput("the input is constant: nothing to identify")
    top = float(np.max(np.abs(u)))
    return [top * j / n for j in range(n)]


# one BLAS thread: the fits are of a few columns, where threads only fight over the cores (a
# 340k-row recording: 22 s against 49 s on a loaded 2-core machine), as in the diagnosis
@threadpool_limits.wrap(limits=1, user_api="blas")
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
    progress: bool | None = False,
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

    A training part too small to fit is refused (``check_training``), not scored. The cost is
    linear in the record's length (each fit reduces the rows to a small triangular factor, in
    blocks); ``progress``: a bar of the fits on stderr (``None``: on a terminal only).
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
    if measured is not None and np.count_nonzero(np.asarray(measured, bool)) < 10:
        n_fresh = int(np.count_nonzero(np.asarray(measured, bool)))
        raise BadInput(
            f"{n_fresh} of {np.size(u)} samples measured (fresh; the others held an old position): "
            "fewer than 10, nothing to identify"
        )
    if thresholds is None:
        r = _choose_grid(u, y, measured, n_thresholds, train_fraction)
    else:
        r = list(thresholds)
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
    n_train = int(round(train_fraction * u.size))
    notes = check_training(X, n_train, train_fraction)
    w_floor = 1e-4 * np.ptp(y) / np.ptp(u) if np.ptp(u) > 0 else 0.0
    train = slice(0, n_train)
    sol = _nnls(X, y, train, w_floor)
    state, order = None, 0
    if start_state and n_train >= 40:
        from tqdm import tqdm

        lo, hi = v_range if v_range is not None else (float(np.min(u_all)), float(np.max(u_all)))
        bar = tqdm(
            total=_STATE_FITS,
            desc="hil identify: start state",
            unit="fit",
            leave=False,
            disable=not progress if progress is not None else None,
        )
        try:
            state, order = _start_state(
                plays, X, y, n_train, sol, float(u_all[0]), r_arr, lo, hi, w_floor, bar.update
            )
        finally:
            bar.close()
        if state is not None:
            X = plays(state)
            sol = _nnls(X, y, train, w_floor)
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
        notes=notes,
    )


PER_PARAMETER = 10  # training samples per fitted parameter (each weight, the offset), at least


def check_training(X: np.ndarray, n_train: int, train_fraction: float) -> list[str]:
    """Refuse a training part that leaves too little to fit: fewer than ``PER_PARAMETER``
    samples for each weight and the offset (``dbo.dat --train-fraction 0.001``: 8 samples, a
    held-out RMS of 132 % of the span, once reported as a result). The notes say which plays the
    training part never moves while the held-out part does: the input does not reach their
    thresholds there, so their weights are not fitted but left at 0, and the held-out figure
    scores that."""
    n, k = X.shape
    need = PER_PARAMETER * (k + 1)
    if n_train < need:
        raise BadInput(
            f"--train-fraction {train_fraction:g} leaves {n_train} of {n} samples to fit; {k} weights "
            f"and an offset need {need} or more ({PER_PARAMETER} each): give a larger fraction or "
            "fewer operators (--n)"
        )
    if n_train >= n:
        return []
    idle = np.flatnonzero((np.ptp(X[:n_train], axis=0) == 0) & (np.ptp(X[n_train:], axis=0) > 0))
    return [
        f"the training part (the first {n_train} samples) never reaches the threshold of operator "
        f"{j + 1}, the held-out part does: its weight is not fitted (left at 0)"
        for j in idle
    ]


_BLOCK = 1 << 16  # rows a least-squares block reduces at once (a few MB, whatever the record's size)
# the start state's fits, for the progress bar: 2 x (17 grid points + a bounded line search) and
# 2 x (81 grid points + 80 Nelder-Mead steps), and the judging fits (about 310 in all)
_STATE_FITS = 2 * (17 + 20) + 2 * (81 + 80) + 3


Rows = slice | list[slice] | np.ndarray  # a range, ranges, or indices of rows


def _parts(X: np.ndarray, y: np.ndarray, rows: Rows):
    """``(X, y)`` on ``rows`` in blocks of ``_BLOCK`` rows: views for ranges, small copies for
    index arrays (the rows are never copied whole)."""
    if isinstance(rows, slice | list):
        for r in [rows] if isinstance(rows, slice) else rows:
            lo, hi, _ = r.indices(X.shape[0])
            for s in range(lo, hi, _BLOCK):
                e = min(s + _BLOCK, hi)
                yield X[s:e], y[s:e]
    else:
        idx = np.asarray(rows)
        for s in range(0, idx.size, _BLOCK):
            part = idx[s : s + _BLOCK]
            yield X[part], y[part]


def _reduce(X: np.ndarray, y: np.ndarray, rows: Rows) -> tuple[np.ndarray, np.ndarray, float]:
    """The least squares of ``[X, 1] s ~ y`` on ``rows`` reduced to ``(R, q, rho2)``:
    ``|[X, 1] s - y|^2 = |R s - q|^2 + rho2``, ``R`` upper triangular (columns + 1 square): the
    Cholesky factor of ``[X, 1, y]``'s Gram matrix, summed block by block (one pass of matrix
    products: linear in the rows, a few MB whatever the record's size), with the columns scaled to
    unit norm; a Gram matrix that is not positive definite (a play that never moves) by a QR
    factorisation of the blocks instead. ``rho2`` carries the Gram's rounding: ``_sse`` gives the
    exact sum of squares of a solution."""
    k = X.shape[1] + 1
    G = np.zeros((k + 1, k + 1))
    for Xb, yb in _parts(X, y, rows):
        G[:-2, :-2] += Xb.T @ Xb
        G[:-2, -2] += Xb.sum(axis=0)
        G[:-2, -1] += Xb.T @ yb
        G[-2, -2] += Xb.shape[0]
        G[-2, -1] += yb.sum()
        G[-1, -1] += yb @ yb
    G = np.triu(G) + np.triu(G, 1).T
    d = np.sqrt(np.diag(G))
    d[d == 0] = 1.0
    try:
        L = np.linalg.cholesky(G / np.outer(d, d))
        R = L.T * d  # the factor of the unscaled Gram: R^T R = G
    except np.linalg.LinAlgError:
        R = np.zeros((0, k + 1))
        for Xb, yb in _parts(X, y, rows):
            block = np.column_stack([Xb, np.ones(Xb.shape[0]), yb])
            R = np.linalg.qr(np.vstack([R, block]), mode="r")
        R = np.vstack([R, np.zeros((max(0, k + 1 - R.shape[0]), k + 1))])
    return R[:k, :k], R[:k, k], float(R[k, k] ** 2)


def _sse(X: np.ndarray, y: np.ndarray, rows: Rows, s: np.ndarray) -> float:
    """The sum of squares of ``y - X w - y_0`` on ``rows``, ``s = (w, y_0)``, block by block."""
    out = 0.0
    for Xb, yb in _parts(X, y, rows):
        e = yb - Xb @ s[:-1] - s[-1]
        out += float(e @ e)
    return out


def _nnls(X: np.ndarray, y: np.ndarray, rows: Rows, w_floor: float) -> np.ndarray:
    """Weights ``>= 0`` (the first at least ``w_floor``) and a free offset, least squares on
    ``rows`` (on its reduction ``_reduce``: the same solution, at a cost linear in the rows)."""
    return _nnls_reduced(*_reduce(X, y, rows)[:2], w_floor)


def _nnls_reduced(R: np.ndarray, q: np.ndarray, w_floor: float) -> np.ndarray:
    scale = np.linalg.norm(R, axis=0)  # the columns' norms, as of the rows they reduce
    scale[scale == 0] = 1.0
    lb = np.zeros(R.shape[1])
    lb[-1] = -np.inf
    lb[0] = w_floor * scale[0]
    return lsq_linear(R / scale, q, bounds=(lb, np.inf), method="bvls").x / scale


def loop_thresholds(u: np.ndarray, n: int) -> list[float]:
    """``N`` thresholds equidistant over ``[0, (max u - min u) / 2)``: the plays that the input's
    loops move again and again (a unipolar input's plays above half its span move on its first
    rise only)."""
    half = 0.5 * float(np.max(u) - np.min(u))
    return [half * j / n for j in range(n)]


def _choose_grid(u, y, measured, n: int, train_fraction: float) -> list[float]:
    """The default thresholds: ``default_thresholds`` (the whole input, the virgin rise included),
    or ``loop_thresholds`` when the input is unipolar and the loops' finer grid fits the training
    part's four interleaved select blocks better (weights fitted on the rest, virgin state): a
    recording of many loops (DBO: 1.11 % held out against 1.79 %) is mostly loops, one rise and
    fall (a fresh simulator run) mostly its virgin rise."""
    span = default_thresholds(u, n)
    loops = loop_thresholds(u, n)
    n_train = int(round(train_fraction * u.size))
    if np.allclose(span, loops) or n_train < max(40, PER_PARAMETER * (n + 1)):
        return span
    keep = None if measured is None else np.asarray(measured, bool)
    ym = y if keep is None else y[keep]
    um = u if keep is None else u[keep]
    n_train = int(round(train_fraction * um.size))
    w_floor = 1e-4 * np.ptp(ym) / np.ptp(um) if np.ptp(um) > 0 else 0.0
    fit, judge = _blocks(n_train)
    best, out = np.inf, span
    for r in (span, loops):
        X = PrandtlIshlinskii(np.asarray(r), np.ones(n)).plays(u)
        X = X if keep is None else X[keep]
        s = _nnls(X, ym, fit, w_floor)
        e = ym[judge] - X[judge] @ s[:-1] - s[-1]
        if float(e @ e) < best:
            best, out = float(e @ e), r
    return out


def _blocks(n_train: int) -> tuple[list[slice], np.ndarray]:
    """The training rows less four interleaved select blocks (a quarter of them), as ranges, and
    the blocks' rows."""
    sel = np.zeros(n_train, bool)
    length = max(1, n_train // 16)
    for b in range(4):
        start = int(round((b + 0.5) * n_train / 4 - length / 2))
        sel[max(0, start) : start + length] = True
    edges = np.flatnonzero(np.diff(np.r_[0, (~sel).astype(np.int8), 0]))  # starts and ends of runs
    return [slice(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)], np.flatnonzero(sel)


def _start_state(
    plays, X0, y, n_train, sol, v0, r, v_min, v_max, w_floor, tick=lambda n=1: None
) -> tuple[np.ndarray | None, int]:
    """The play state at the recording's start (``hil.diagnose.state``) and its order (0: virgin):
    each state judged with the weights refitted for it; fitted on the training part less four
    interleaved select blocks (a quarter of it), each order kept when it pays on those blocks,
    then the order kept refitted on the whole training part."""
    from hil.diagnose.state import choose, estimate_states
    from hil.diagnose.where import noise_floor

    train = np.arange(n_train)
    fit, judge = _blocks(n_train)

    def cost_for(rows: Rows):
        def cost(z: np.ndarray) -> float:  # the weights refitted for each state
            X = plays(z)
            s = _nnls_reduced(*_reduce(X, y, rows)[:2], w_floor)
            tick()
            return _sse(X, y, rows, s)

        return cost

    def resid(z: np.ndarray) -> np.ndarray:
        X = plays(z)
        s = _nnls(X, y, fit, w_floor)
        tick()
        return y[judge] - X[judge] @ s[:-1] - s[-1]

    floor = noise_floor(y[train] - X0[train] @ sol[:-1] - sol[-1], 1.0, 0.0)
    k, _ = choose(estimate_states(cost_for(fit), v0, r, v_min, v_max), resid, floor, 0.05)
    if k == 0:
        return None, 0
    # the state of that order refitted on the whole training part
    return estimate_states(cost_for(slice(0, n_train)), v0, r, v_min, v_max)[k], k

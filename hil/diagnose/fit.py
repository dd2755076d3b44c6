"""Replaying a recording through the nominal simulator and fitting candidate effects to it.

The replay is the simulator's own chain (``hil.physics``: amplifier, PI, the model's effects),
without the encoder's quantisation and noise (they belong to the noise floor). A candidate effect
is fitted on the training samples only: through its linear coefficients (least squares on the
responses of its unit ``basis`` effects) or its few nonlinear parameters (scipy
``least_squares``). A constant sensor offset is a nuisance parameter of every fit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares, minimize_scalar

from hil.effects import EFFECTS, Effect
from hil.hysteresis import PrandtlIshlinskii
from hil.physics import Actuator, AmplifierModel

CANDIDATES = ("weights", *EFFECTS)


class Chain:
    """The nominal chain for one recording: ``y = Actuator(v = Amplifier(u))``, lagged by ``lag``
    samples (a loop recording measures ``y[k]`` before it sends ``u[k]``)."""

    def __init__(self, model, t: np.ndarray, u: np.ndarray, lag: int = 0):
        self.t = np.asarray(t, float)
        self.dt = float(np.median(np.diff(self.t)))
        self.v = AmplifierModel(model.amplifier, self.dt).apply(np.asarray(u, float))
        self.actuator = Actuator(model)
        r = np.asarray(model.thresholds)
        self.plays = PrandtlIshlinskii(r, np.ones(r.size)).plays(self.v)
        self.lag = int(lag)
        self.ctx = {
            "dt": self.dt,
            "duration": float(self.t[-1] - self.t[0]),
            "signal_period": model.encoder.signal_period,
            "rate_max": float(np.percentile(np.abs(np.diff(self.v)), 99) / self.dt) or 1.0,
            "u_span": float(np.ptp(self.v)) or 1.0,
        }

    def run(self, weights: np.ndarray, effects=(), y_pi: np.ndarray | None = None) -> np.ndarray:
        y = self.plays @ weights if y_pi is None else y_pi
        y = self.actuator.simulate(self.t, self.v, extra=effects, y_pi=y, weights=weights)
        if self.lag:
            y = np.concatenate([np.full(self.lag, y[0]), y[: -self.lag]])
        return y


@dataclass
class Fit:
    """A fitted candidate: the effect (or new weights), the offset and the prediction."""

    name: str
    params: dict
    effects: list[Effect]
    weights: np.ndarray
    offset: float
    n_params: int
    predict: object = field(repr=False, default=None)  # Chain -> prediction (for a validation record)


def _offset_fit(residual: np.ndarray) -> float:
    return float(np.mean(residual))


def fit_candidate(
    name: str, chain: Chain, y: np.ndarray, train: slice, weights: np.ndarray, fixed: list[Effect]
) -> Fit:
    """Fit candidate ``name`` added to the current model (``weights``, ``fixed`` effects)."""
    yt = y[train]
    if name == "weights":
        # the weights re-fitted as a deviation from the current ones, with a light ridge towards
        # no change: a weight the training data never excites stays where it was
        base = chain.run(weights, fixed, y_pi=np.zeros_like(chain.v))
        cols = [chain.run(weights, fixed, y_pi=chain.plays[:, j]) - base for j in range(weights.size)]
        A = np.column_stack([*cols, np.ones(y.size)])
        r = yt - chain.run(weights, fixed)[train]
        At = A[train]
        scale = np.linalg.norm(At, axis=0)
        ridge = np.diag(np.sqrt(1e-3) * scale)
        ridge[-1, -1] = 0.0  # no ridge on the offset
        sol, *_ = np.linalg.lstsq(
            np.vstack([At, ridge]), np.concatenate([r, np.zeros(A.shape[1])]), rcond=None
        )
        w = np.maximum(weights + sol[:-1], 0.0)
        if w[0] <= 0:  # keep Assumption 5 usable: a vanishing first weight is kept tiny, not zero
            w[0] = 1e-6 * max(float(np.max(w)), 1e-30)
        off = float(np.mean(yt - chain.run(w, fixed)[train]))
        return Fit(
            "weights",
            {"weights": w.tolist()},
            list(fixed),
            w,
            off,
            weights.size,
            lambda ch, w=w, f=list(fixed): ch.run(w, f),
        )
    cls = EFFECTS[name]
    ctx = dict(chain.ctx)
    y_cur = chain.run(weights, fixed)
    ctx["peak_hz"] = _spectral_peak(yt - y_cur[train], chain.dt)
    ctx["y_range"] = (float(np.min(y_cur)), float(np.max(y_cur)))
    basis = cls.basis(ctx)
    if basis:
        # the linear effects already in the model are refitted jointly with the new one: effects
        # found one after the other would otherwise keep what the first one wrongly absorbed
        joint = [type(e) for e in fixed if type(e).basis(ctx)]
        others = [e for e in fixed if not type(e).basis(ctx)]
        groups = [(c, c.basis(ctx)) for c in joint] + [(cls, basis)]
        base = chain.run(weights, others)
        cols = [chain.run(weights, [*others, b]) - base for _, bs in groups for b in bs]
        A = np.column_stack([*cols, np.ones(y.size)])
        sol, *_ = np.linalg.lstsq(A[train], yt - base[train], rcond=None)
        rebuilt, i = [], 0
        for c, bs in groups:
            rebuilt.append(c.from_coefficients(sol[i : i + len(bs)], ctx))
            i += len(bs)
        eff = rebuilt[-1]
        effects = [*others, *rebuilt]
        return Fit(
            name,
            eff.params,
            effects,
            weights,
            float(sol[-1]),
            len(basis),
            lambda ch, es=effects, w=weights: ch.run(w, es),
        )
    space = cls.nonlinear(ctx)
    names = list(space)

    def build(x):
        return cls.from_nonlinear(dict(zip(names, (float(v) for v in x), strict=True)), ctx)

    def resid(x):
        r = yt - chain.run(weights, [*fixed, build(x)])[train]
        return r - r.mean()

    lo = np.array([space[k][1] for k in names])
    hi = np.array([space[k][2] for k in names])
    if len(names) == 1:
        res = minimize_scalar(
            lambda x: float(np.sum(resid([x]) ** 2)),
            bounds=(lo[0], hi[0]),
            method="bounded",
            options={"xatol": 1e-3 * (hi[0] - lo[0]) + 1e-12},
        )
        best = np.array([res.x])
    else:
        # a coarse grid first (these objectives have many local minima: a resonance's ringing,
        # a saturation's knee), then a local refinement from the best few grid points
        grids = [
            np.geomspace(a, b, 14) if a > 0 else np.linspace(a, b, 14)[1:]
            for a, b in zip(lo, hi, strict=True)
        ]
        pts = np.array(np.meshgrid(*grids, indexing="ij")).reshape(len(names), -1).T
        init = np.clip(np.array([space[k][0] for k in names]), lo, hi)
        pts = np.vstack([init, pts])
        costs = np.array([float(np.sum(resid(p) ** 2)) for p in pts])
        best, cost = pts[int(np.argmin(costs))], float(np.min(costs))
        for x0 in pts[np.argsort(costs)[:3]]:
            x0 = np.clip(x0, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
            r = least_squares(resid, x0, bounds=(lo, hi), x_scale=np.maximum(np.abs(x0), 1e-12), max_nfev=40)
            if 2 * r.cost < cost:
                best, cost = r.x, 2 * r.cost
    eff = build(best)
    off = _offset_fit(yt - chain.run(weights, [*fixed, eff])[train])
    return Fit(
        name,
        eff.params,
        [*fixed, eff],
        weights,
        off,
        len(names),
        lambda ch, e=eff, w=weights, f=list(fixed): ch.run(w, [*f, e]),
    )


def _spectral_peak(r: np.ndarray, dt: float) -> float | None:
    """Frequency [Hz] of the largest peak of the residual's spectrum above a tenth of Nyquist."""
    from scipy.signal import welch

    if r.size < 64:
        return None
    f, p = welch(r - r.mean(), fs=1.0 / dt, nperseg=min(1024, r.size))
    m = f > 0.05 / dt
    if not m.any():
        return None
    return float(f[m][np.argmax(p[m])])

"""Rate dependence: play thresholds that widen with the input rate, so the loop widens with speed.

``r_j(t) = r_j + widen_max x^p / (1 + x^p)`` with ``x = |du/dt| / rate_scale``, for every operator
(the one with ``r_1 = 0`` too): a widening that grows with the rate and saturates at ``widen_max``
[V] above ``rate_scale`` [V/s]. The law's exponent ``p`` [-] (a Hill function) spans a power law
(rates well below ``rate_scale``), a soft saturation (``p = 1``) and a near step (large ``p``).
The rate is the one the material responds to: the input's, smoothed by a first-order lag of
``rate_tau`` [s] (0, the default: the raw rate).
The effect is the difference between this rate-dependent PI model and the rate-independent one,
with the weights of the model it is bound to. Unlike a delay, the lag it builds up during a fast
ramp persists into the dwell that follows (the widened dead band keeps its memory).
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from hil.effects.base import Effect, sample_time
from hil.hysteresis import clamp, virgin_state
from hil.jit import njit


@njit(cache=True, nogil=True)
def _rate_plays(u, rate, r, w, widen_max, rate_scale, p, x, out):  # pragma: no cover - compiled
    for k in range(u.shape[0]):
        acc = 0.0
        a = (abs(rate[k]) / rate_scale) ** p
        widen = widen_max * a / (1.0 + a)
        for j in range(r.shape[0]):
            rj = r[j] + widen
            xj = clamp(x[j], u[k] - rj, u[k] + rj)
            x[j] = xj
            acc += w[j] * xj
        out[k] = acc


@njit(cache=True, nogil=True)
def _rate_play_matrix(u, rate, r, widen_max, rate_scale, p, x, out):  # pragma: no cover - compiled
    for k in range(u.shape[0]):
        a = (abs(rate[k]) / rate_scale) ** p
        widen = widen_max * a / (1.0 + a)
        for j in range(r.shape[0]):
            rj = r[j] + widen
            xj = clamp(x[j], u[k] - rj, u[k] + rj)
            x[j] = xj
            out[k, j] = xj


def rate_plays(
    t,
    u,
    r,
    widen_max: float,
    rate_scale: float,
    exponent: float = 1.0,
    rate_tau: float = 0.0,
    state: np.ndarray | None = None,
) -> np.ndarray:
    """Outputs ``(len(u), N)`` of the rate-widened play operators (thresholds ``r`` [V]) from
    ``state`` (the plays' outputs before the first sample; None: the virgin state): the regressors
    of a PI model with this rate dependence."""
    u = np.ascontiguousarray(u, float)
    r = np.asarray(r, float)
    out = np.empty((u.size, r.size))
    if u.size:
        x = virgin_state(float(u[0]), r) if state is None else _state_for(state, r)
        rate = _rate(t, u, rate_tau)
        _rate_play_matrix(u, rate, r, float(widen_max), float(rate_scale), float(exponent), x, out)
    return out


def _state_for(state, r: np.ndarray) -> np.ndarray:
    """A copy of the plays' start ``state`` [V], one value per threshold of ``r``: the compiled
    kernels write the state in place, one entry per operator, and do not check its length."""
    x = np.array(state, float)
    if x.shape != r.shape:
        raise ValueError(f"a start state of {x.size} play operators for {r.size} thresholds")
    return x


def _rate(t, u, rate_tau: float = 0.0):
    """The input rate [V/s] the material responds to: the backward difference, smoothed by a
    first-order lag of ``rate_tau`` [s] (0: none), from rest."""
    rate = np.zeros_like(u)
    if u.size > 1:
        rate[1:] = np.diff(u) / np.diff(t)
        if rate_tau > 0:
            a = float(np.exp(-sample_time(t) / rate_tau))
            rate = lfilter([1.0 - a], [1.0, -a], rate)
    return rate


class RateDependence(Effect):
    name = "rate_dependence"
    stage = "input"
    defaults = {"widen_max": 2.0, "rate_scale": 500.0, "exponent": 1.0, "rate_tau": 0.0}
    required = ("widen_max", "rate_scale")  # no neutral value: a model file gives them

    def validate(self) -> None:
        p = self.params
        if p["widen_max"] < 0 or p["rate_scale"] <= 0 or p["exponent"] <= 0 or p["rate_tau"] < 0:
            raise ValueError("widen_max and rate_tau must be >= 0, rate_scale and exponent > 0")
        self.r = np.array([0.0])
        self.w = np.array([0.0])
        self.state: np.ndarray | None = None  # the plays' outputs before the record (None: virgin)

    def bind(self, thresholds, weights) -> RateDependence:
        self.r = np.asarray(thresholds, float)
        self.w = np.asarray(weights, float)
        return self

    def at_state(self, state: np.ndarray | None) -> RateDependence:
        """This rate law on a record that starts with the plays at ``state`` (None: virgin)."""
        out = RateDependence(**self.params).bind(self.r, self.w)
        out.state = None if state is None else np.asarray(state, float)
        return out

    def _pi(self, t, u, widen_max):
        out = np.empty(u.size)
        x = virgin_state(float(u[0]), self.r) if self.state is None else _state_for(self.state, self.r)
        _rate_plays(
            np.ascontiguousarray(u, float),
            _rate(t, u, float(self.params["rate_tau"])),
            self.r,
            self.w,
            float(widen_max),
            float(self.params["rate_scale"]),
            float(self.params["exponent"]),
            x,
            out,
        )
        return out

    def apply(self, t, u, y):
        if u.size == 0:
            return y.copy()
        return y + self._pi(t, u, self.params["widen_max"]) - self._pi(t, u, 0.0)

    def stepper(self, dt):
        return _RateStep(self, dt)


class _RateStep:
    def __init__(self, eff: RateDependence, dt: float):
        self.eff, self.dt = eff, dt
        self.prev = None
        tau = float(eff.params["rate_tau"])
        self.a = float(np.exp(-dt / tau)) if tau > 0 else 0.0
        self.rate = 0.0  # the smoothed rate
        self.x = self.x0 = None
        self.buf_u, self.buf_rate, self.buf_out = np.empty(1), np.empty(1), np.empty(1)

    def step(self, u, y, t):
        e = self.eff
        if self.prev is None:
            self.x = virgin_state(float(u), e.r)
            self.x0 = self.x.copy()
        rate = 0.0 if self.prev is None else (u - self.prev) / self.dt
        self.rate = rate = self.a * self.rate + (1.0 - self.a) * rate
        self.prev = u
        self.buf_u[0] = u
        self.buf_rate[0] = rate
        p = e.params
        _rate_plays(
            self.buf_u,
            self.buf_rate,
            e.r,
            e.w,
            p["widen_max"],
            p["rate_scale"],
            p["exponent"],
            self.x,
            self.buf_out,
        )
        y_rd = self.buf_out[0]
        _rate_plays(
            self.buf_u, self.buf_rate, e.r, e.w, 0.0, p["rate_scale"], p["exponent"], self.x0, self.buf_out
        )
        return y + y_rd - self.buf_out[0]

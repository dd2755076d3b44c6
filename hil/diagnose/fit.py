"""Candidate models as re-identifications: PI weights and effects fitted jointly on the fit samples.

A candidate is a set of names (``weights`` and effects of ``hil.effects``, plus the amplifier's
``bandwidth``). For given nonlinear parameters ``theta`` (a delay, a resonance, a rate law, a
bandwidth) the chain's output is linear in the rest: the PI weights (the play outputs as columns,
``w >= 0`` as ``hil identify`` fits them, bounded least squares), creep gains over relaxation times
from a few samples to half the record, drift, asymmetry dead zones and the encoder's harmonics
(the last two linearised at the previous solution's position and refitted twice), and a sensor
offset. So each candidate is a variable-projection problem: a dense grid over ``theta`` with the
linear part solved at each point, then a local refinement from the best grid points. The
prediction that is scored always runs the simulator's own chain (``hil.physics``) with the fitted
effect objects, so what is scored is what the augmented model file will do. A rate law must vary
over the rates the recording has (``RATE_CONTRAST``): one saturated at every recorded rate shifts
every moving threshold alike, a static change of the threshold grid (a weight error), not a rate
dependence. A drift is fitted with the rest, unless that leaves a trend where the input rests
(``AtRest``: no PI of any grid moves there) of ``Z_REST`` standard errors and half the rests' own
rate: then the loop's misfit has taken part of the ramp, and the drift's rate is the one the rests
show (a linear constraint: the fit's residual has no trend at rest).

Forms whose order is a count of linear columns have it chosen by the data (``Problem._order``: a
higher order kept when it pays on the select rows as an effect must): the drift's degree in time
(1, a ramp, to ``DRIFT_ORDER_MAX``: a warm-up, a slow cycle), the harmonics of the encoder's phase in
its interpolation error (2 to ``ENCODER_ORDER_MAX``), and the operator count of ``thresholds``: the PI
refitted on a denser grid (``DENSE_COUNTS``) that holds the model's own thresholds and reaches the
largest threshold the input can move, for a rig whose loop has knees the model's grid lacks.
"""

from __future__ import annotations

import copy
import math
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from scipy.optimize import lsq_linear, minimize
from scipy.signal import lfilter, lfilter_zi

from hil.diagnose.pays import real_and_matters
from hil.diagnose.where import AtRest
from hil.effects import Effect
from hil.effects.asymmetry import Asymmetry
from hil.effects.creep import Creep
from hil.effects.delay import Delay
from hil.effects.drift import Drift, shape_columns
from hil.effects.dynamics import Dynamics
from hil.effects.interpolation_error import InterpolationError
from hil.effects.rate_dependence import RateDependence, rate_plays
from hil.hysteresis import PrandtlIshlinskii
from hil.model import Model
from hil.physics import Actuator, AmplifierModel

EFFECT_CANDIDATES = (
    "creep",
    "dynamics",
    "delay",
    "drift",
    "rate_dependence",
    "asymmetry",
    "encoder_error",
    "bandwidth",
    "thresholds",
)
CANDIDATES = ("weights", *EFFECT_CANDIDATES)
NONLINEAR = ("dynamics", "delay", "rate_dependence", "bandwidth")
# the operator counts of the ``thresholds`` candidate's denser grids (each with the model's own
# thresholds in it, so the nominal is nested), over the input's reach: the data choose the count, a
# denser one kept when it pays on the select rows (``Problem._order``)
DENSE_COUNTS = (8, 16, 32)
# the highest degree of the drift's polynomial in time (1: a ramp): the data choose the degree, a
# higher one kept when it pays on the select rows (``Problem._order``): a warm-up, a slow cycle
DRIFT_ORDER_MAX = 8
# the highest harmonic of the encoder's phase in its interpolation error (2: offsets and a gain
# mismatch); the data choose it as the drift's degree
ENCODER_ORDER_MAX = 5
# the asymmetry's dead zones, evenly over the position's reach (each grid holding the one before):
# the search and the selection judge the first, the chosen model's refit takes a finer one when it
# pays on the select rows (``Problem.asymmetry_knots``)
ASYMMETRY_KNOTS = (3, 7, 15)
# forms whose order is a count of linear columns, not a parameter
ORDERS = ("thresholds", "drift", "encoder_error", "creep")
N_CREEP = 6  # relaxation times of the creep basis
RIDGE = 1e-3  # pull of the weights towards the model's, relative to their columns' energy
# a rate law must vary over the rates recorded: its widening at the slow quarter of the moves at
# most this share of its widening at the fast end. A law saturated at every recorded rate
# widens every moving threshold alike: a static change of the threshold grid, a weight error
# that the refit at the model's thresholds cannot reach, not a rate dependence (on one
# trajectory it fits the grid's misfit; on another it does not transfer)
RATE_CONTRAST = 0.5
CONTRAST_EDGE = 0.1  # a law within this share of ``RATE_CONTRAST`` is at the edge of its form
ZIGZAG_SHARE = 0.1  # a dead zone's gain below this share of the largest does not bend the map
# a drift fitted with the weights that leaves a trend at rest of this many standard errors has
# taken part of the loop's misfit: the drift is then the rate the rests show (``AtRest``)
Z_REST = 3.0
REST_SHARE = 0.5  # ... and at least this share of the rests' own rate
# the dampings of the amplifier's second-order low-pass on the grid (1: two equal real poles, 2:
# two real poles 14 times apart); the second order is kept only when it pays on the select rows
# beside the best single pole (``Problem._order``), so one pole is the candidate's form wherever
# a second order cannot be told from a delay or a rate law
BANDWIDTH_DAMPINGS = (0.6, 1.0, 2.0)

# the highest frequency a resonance or the amplifier's bandwidth may take, as a share of the sample
# rate (below Nyquist: a mode above it cannot be told from a delay or a rate law)
F_MAX = 0.45
# the longest lag of the fast pole a resonance is seen with (``Dynamics``' ``tau``), in samples: a
# pole above the sample rate (``tau <= dt / 2 pi``), which a record shows only as a lag of the mode's
# phase; a longer lag is a delay, or a pole of the amplifier's ``bandwidth``
TAU_MAX = 1.0 / (2.0 * math.pi)
DELAY_MAX = 40.0  # the longest delay, in samples

Lowpass = tuple[float, float]  # the amplifier's bandwidth [Hz] and damping (0: one real pole)
CHAINS_KEPT = 48  # chains of other low-passes kept (``Chain.with_bandwidth``)


def _lowpass(th: dict) -> Lowpass:
    return float(th["f_c"]), float(th.get("zeta", 0.0))


class Chain:
    """The nominal chain for one recording: ``y = Actuator(v = Amplifier(u))``, lagged by ``lag``
    samples (a loop recording measures ``y[k]`` before it sends ``u[k]``), its play operators
    starting at ``state`` [V] (None: the virgin state; ``hil.diagnose.state``)."""

    def __init__(
        self,
        model: Model,
        t: np.ndarray,
        u: np.ndarray,
        lag: int = 0,
        bandwidth: Lowpass | None = None,
        state: np.ndarray | None = None,
    ):
        self.model = model
        self.t = np.asarray(t, float)
        self.u = np.asarray(u, float)
        self.dt = float(np.median(np.diff(self.t)))
        amp = model.amplifier
        if bandwidth is not None:  # the amplifier's low-pass (``Lowpass``)
            amp = replace(amp, bandwidth=bandwidth[0], damping=bandwidth[1])
        self.v = AmplifierModel(amp, self.dt).apply(self.u)
        self.actuator = Actuator(model)
        if state is not None:  # the model's own effects that run plays start there too
            self.actuator.effects = [e.at_state(state) for e in self.actuator.effects]
        self.r = np.asarray(model.thresholds, float)
        self.state = None if state is None else np.asarray(state, float)
        self.plays = PrandtlIshlinskii(self.r, np.ones(self.r.size)).plays(self.v, self.state)
        self.lag = int(lag)
        # the chains of other low-passes, the most recently used last (``with_bandwidth``)
        self._bw: OrderedDict[Lowpass, Chain] = OrderedDict()
        self.columns: dict[tuple, np.ndarray] = {}  # the solve's column blocks built on this chain

    def at_state(self, state: np.ndarray | None) -> Chain:
        """This chain with its play operators starting at ``state`` [V] (None: virgin): the same
        amplifier output, the plays replayed (``hil.diagnose.state`` tries many states)."""
        ch = copy.copy(self)
        ch.state = None if state is None else np.asarray(state, float)
        ch.plays = PrandtlIshlinskii(self.r, np.ones(self.r.size)).plays(self.v, ch.state)
        ch.actuator = Actuator(self.model)
        if state is not None:
            ch.actuator.effects = [e.at_state(state) for e in ch.actuator.effects]
        ch._bw, ch.columns = OrderedDict(), {}
        return ch

    @cached_property
    def rates(self) -> tuple[float, float]:
        """The amplifier output's slow and fast moving rates [V/s] (``recorded_rates``)."""
        return recorded_rates(self.v, self.dt)

    def with_bandwidth(self, lowpass: Lowpass | None) -> Chain:
        """The chain with the amplifier's low-pass ``lowpass`` (None: the model's)."""
        if lowpass is None:
            return self
        key = (round(float(lowpass[0]), 9), round(float(lowpass[1]), 9))
        if key in self._bw:
            self._bw.move_to_end(key)
        else:
            # a search visits hundreds of low-passes, each chain with its columns some MB: keep
            # the last few (a chain rebuilt is the same chain)
            self._bw[key] = Chain(self.model, self.t, self.u, self.lag, bandwidth=key, state=self.state)
            if len(self._bw) > CHAINS_KEPT:
                self._bw.popitem(last=False)
        return self._bw[key]

    def dense_grid(self, n: int) -> np.ndarray:
        """A grid of about ``n`` equidistant thresholds [V] from 0 to the largest that can move (half
        the input's span, or its largest magnitude from the virgin state) or the model's last, the
        model's own thresholds in it."""
        top = max(0.5 * float(np.ptp(self.v)), float(np.max(np.abs(self.v))), float(self.r[-1]))
        fine = np.linspace(0.0, top, n + 1)[:-1] if top > 0 else np.zeros(1)
        step = fine[1] - fine[0] if fine.size > 1 else 1.0
        keep = [x for x in fine if np.min(np.abs(self.r - x)) > 0.25 * step]
        return np.unique(np.concatenate([self.r, keep]))

    def plays_for(self, r: np.ndarray) -> np.ndarray:
        """The play outputs [V] of thresholds ``r`` (cached), from this chain's start state
        interpolated over the model's thresholds (virgin: the virgin state)."""
        key = ("plays", r.tobytes())
        if key not in self.columns:
            z0 = None if self.state is None else np.interp(r, self.r, self.state)
            self.columns[key] = PrandtlIshlinskii(r, np.ones(r.size)).plays(self.v, z0)
        return self.columns[key]

    def shift(self, y: np.ndarray) -> np.ndarray:
        if not self.lag:
            return y
        return np.concatenate([np.repeat(y[:1], self.lag, axis=0), y[: -self.lag]])

    def run(
        self,
        weights: np.ndarray | Sequence[float],
        effects: Iterable[Effect] = (),
        bandwidth: Lowpass | None = None,
        thresholds: np.ndarray | None = None,
    ) -> np.ndarray:
        """The chain's position [m] (no offset) for ``weights`` and extra ``effects``, on the
        model's thresholds or on ``thresholds`` [V] (the ``thresholds`` candidate's grid)."""
        ch = self.with_bandwidth(bandwidth)
        w = np.asarray(weights, float)
        if thresholds is None:
            extra = [e.at_state(ch.state) for e in effects]
            y = ch.actuator.simulate(ch.t, ch.v, extra=extra, y_pi=ch.plays @ w, weights=w)
        else:
            r = np.asarray(thresholds, float)
            # the start state on this grid, as ``plays_for`` has it: an effect that runs plays of
            # its own (a rate law) runs them on this grid
            z0 = None if ch.state is None else np.interp(r, self.r, ch.state)
            extra = [e.at_state(z0) for e in effects]
            act = Actuator(replace(self.model, thresholds=r.tolist(), weights=w.tolist()))
            y = act.simulate(ch.t, ch.v, extra=extra, y_pi=ch.plays_for(r) @ w, weights=w)
        return ch.shift(y)


@dataclass
class Fit:
    """One fitted candidate: the names in it, the weights, effect objects, bandwidth and offset."""

    names: frozenset
    weights: np.ndarray
    effects: list[Effect]
    offset: float
    theta: dict  # nonlinear parameters by candidate name
    n_params: int
    bandwidth: Lowpass | None = None  # the amplifier's low-pass
    # the chain prediction on the fit recording + offset: set by ``Problem.finish``, absent before
    pred: np.ndarray = field(init=False, repr=False)
    sse: float = math.inf  # of the linear solve on its rows
    ridge: float = 0.0  # pull of the weights towards the model's
    drift_at_rest: bool = False  # the drift's rate read where the input rests (``Z_REST``)
    thresholds: np.ndarray | None = None  # the ``thresholds`` candidate's grid [V] (None: the model's)

    def predict(self, chain: Chain) -> np.ndarray:
        """The chain's position on another recording (no offset)."""
        return chain.run(self.weights, self.effects, self.bandwidth, self.thresholds)

    def params(self, name: str) -> dict:
        if name == "weights":
            return {"weights": [float(w) for w in self.weights]}
        if name == "thresholds":
            assert self.thresholds is not None, "a fit with 'thresholds' in its names has a grid"
            return {
                "thresholds": [float(r) for r in self.thresholds],
                "weights": [float(w) for w in self.weights],
            }
        if name == "bandwidth":
            assert self.bandwidth is not None, "a fit with 'bandwidth' in its names has one"
            f_c, zeta = self.bandwidth
            return {"f_c": float(f_c), **({"zeta": float(zeta)} if zeta > 0 else {})}
        return jsonable(next(e.params for e in self.effects if e.name == name))


def jsonable(params: dict) -> dict:
    out = {}
    for k, v in params.items():
        out[k] = [float(x) for x in v] if isinstance(v, list | tuple | np.ndarray) else float(v)
    return out


def creep_taus(dt: float, duration: float) -> list[float]:
    """Relaxation times from three samples to a quarter of the record, log-spaced (a log-law creep
    is a sum of such modes, about one per decade)."""
    return [float(x) for x in np.geomspace(3 * dt, max(0.25 * duration, 30 * dt), N_CREEP)]


def recorded_rates(v: np.ndarray, dt: float) -> tuple[float, float]:
    """The input's slow and fast moving rates [V/s]: the 25th and 99th percentiles of ``|dv/dt|``
    where it moves."""
    rate = np.abs(np.diff(v)) / dt
    if not rate.size or not rate.max() > 0:
        return 1.0, 1.0
    moving = rate[rate > 1e-3 * rate.max()]
    return float(np.percentile(moving, 25)), float(np.percentile(moving, 99))


def rate_contrast(th: dict, rates: tuple[float, float]) -> float:
    """How much the rate law ``th`` (``RateDependence``'s Hill law) widens the slow moves of the
    recording, as a share of how much it widens the fast ones (``recorded_rates``)."""

    def hill(r: float) -> float:  # x^p / (1 + x^p), x = r / rate_scale, in logs (no overflow)
        if r <= 0 or th["rate_scale"] <= 0:
            return 0.0 if r <= 0 else 1.0
        z = th["exponent"] * (math.log(r) - math.log(th["rate_scale"]))
        return 1.0 / (1.0 + math.exp(-z)) if z > -700 else 0.0

    slow, fast = rates
    h_fast = hill(fast)
    return hill(slow) / h_fast if h_fast > 0 else 1.0


def varies_with_rate(th: dict, rates: tuple[float, float]) -> bool:
    """Does the rate law ``th`` widen the slow moves of the recording at most ``RATE_CONTRAST``
    times as much as the fast ones?"""
    return rate_contrast(th, rates) <= RATE_CONTRAST


def theta_grid(name: str, ch: Chain, hint: dict) -> list[dict]:
    """The dense grid of nonlinear parameters of candidate ``name``."""
    fs, T = 1.0 / ch.dt, float(ch.t[-1] - ch.t[0])
    if name == "delay":
        return [{"T": k * 0.5 * ch.dt} for k in range(1, 81)]
    if name == "dynamics":
        fmin = max(0.5, 4.0 / T)
        fs_ = list(np.geomspace(fmin, F_MAX * fs, 44))
        if hint.get("peak_hz"):
            fs_ += [hint["peak_hz"] * f for f in (0.97, 1.0, 1.03)]
        # the top damping is the bound's: the least peak a resonance may have
        return [
            {"f_n": f, "zeta": z, "tau": 0.0}
            for f in fs_
            for z in (0.01, 0.04, 0.15, _BOUNDS["dynamics"]["zeta"][1])
        ]
    if name == "bandwidth":  # one real pole, or a second-order low-pass (``BANDWIDTH_DAMPINGS``)
        one = [{"f_c": float(f)} for f in np.geomspace(fs / 400, F_MAX * fs, 22)]
        return one + [{"f_c": th["f_c"], "zeta": z} for th in one for z in BANDWIDTH_DAMPINGS]
    if name == "rate_dependence":
        span = float(np.ptp(ch.v)) or 1.0
        rmax = float(np.percentile(np.abs(np.diff(ch.v)), 99) / ch.dt) or 1.0
        grid = [
            {"widen_max": wm * span, "rate_scale": rs * rmax, "exponent": p, "rate_tau": k * ch.dt}
            for wm in (0.003, 0.01, 0.03, 0.1)
            for rs in (0.05, 0.2, 0.7, 2.5, 10.0)
            for p in (0.5, 1.0, 2.0)
            for k in (0.0, 2.0, 8.0)  # the material's rate: raw, or smoothed over a few samples
        ]
        return [th for th in grid if varies_with_rate(th, ch.rates)]
    return [{}]


# (low, high) of each nonlinear parameter, None: unbounded on that side
_BOUNDS: dict[str, dict[str, tuple[float | None, float | None]]] = {
    "delay": {"T": (0.0, DELAY_MAX)},  # in samples
    # a resonant peak of at least 1.2 dB (zeta <= 0.5); a flatter second-order low-pass is ``bandwidth``
    "dynamics": {"f_n": (0.3, None), "zeta": (0.003, 0.5), "tau": (0.0, TAU_MAX)},  # tau in samples
    # a second-order low-pass from a slight peak (a resonant one is ``dynamics``) to two real poles
    # a hundred times apart
    "bandwidth": {"f_c": (None, None), "zeta": (0.5, 5.0)},
    "rate_dependence": {
        "widen_max": (0.0, None),
        "rate_scale": (None, None),
        "exponent": (0.2, 6.0),
        "rate_tau": (0.0, None),
    },
}


def at_bound(name: str, theta: dict, dt: float, rates: tuple[float, float] | None = None) -> list[str]:
    """The parameters of ``name``'s fitted ``theta`` that sit at a bound of their form: a frequency
    at the top of what the sample rate shows (``F_MAX``), a resonance's damping at its flattest
    (``zeta`` 0.5, where ``bandwidth`` begins) or a second-order bandwidth's at its most peaked
    (where ``dynamics`` begins), a rate law's contrast within ``CONTRAST_EDGE`` of
    ``RATE_CONTRAST`` (given the recording's ``rates``). There the form wanted to be outside itself:
    what it fits is a misfit's shape at the edge of what the recording shows, not that effect (a
    "resonance" at the top frequency beside a delay, a "bandwidth" there beside a drift, both fitting
    a fast pole; a rate law that widens the slow moves half as much as the fast ones, fitting
    another threshold grid). And an asymmetry whose map's slope falls, rises and falls again (or
    the other way: the dead zones' gains change sign twice, each of the three at least
    ``ZIGZAG_SHARE`` of the largest): a static map of a material has one curvature, or an S with one
    inflection; a zigzag of the slope fits the misfit another threshold grid leaves beside the weight
    refit (gains of 0.14-0.45 where the truth rig's quadratic gives 0.0002-0.0035, all one sign)."""
    th = theta.get(name) or {}
    tol = 1e-3
    out = []
    if name == "asymmetry" and th.get("gains"):
        g = np.asarray(th["gains"], float)
        big = g[np.abs(g) >= ZIGZAG_SHARE * np.max(np.abs(g))]
        if np.count_nonzero(np.diff(np.sign(big))) >= 2:
            out.append("gains")
    if name == "rate_dependence" and rates is not None:
        # the law's contrast at its bound: the refinement stops just inside it (beyond, its cost is
        # infinite), so the edge is the last tenth of the way there
        if rate_contrast(th, rates) >= (1 - CONTRAST_EDGE) * RATE_CONTRAST:
            out.append("contrast")
    for k in ("f_n", "f_c"):
        if k in th and th[k] >= (1 - tol) * F_MAX / dt:
            out.append(k)
    if "zeta" in th:
        lo, hi = _BOUNDS[name]["zeta"]
        if name == "dynamics" and hi is not None and th["zeta"] >= (1 - tol) * hi:
            out.append("zeta")
        if name == "bandwidth" and lo is not None and th["zeta"] <= (1 + tol) * lo:
            out.append("zeta")
    return out


def _output_filter(theta: dict, dt: float, M: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Rows ``rows`` of the columns ``M`` (n, m) through the candidate output-stage LTI effects
    (resonance, delay), exactly as ``Dynamics.apply`` and ``Delay.apply`` do to one record."""
    if "dynamics" in theta:  # recursive: the whole record
        b, a = Dynamics(**theta["dynamics"]).coeffs(dt)
        if a.size > 1:
            zi = lfilter_zi(b, a)[:, None] * M[:1]
            M = lfilter(b, a, M, axis=0, zi=zi)[0]
    if "delay" in theta:  # linear interpolation between the samples k and k + 1 back, the first held
        s = theta["delay"]["T"] / dt
        k = int(math.floor(s))
        f = s - k
        a0 = M[np.maximum(rows - k, 0)]
        if f > 0:
            return (1 - f) * a0 + f * M[np.maximum(rows - k - 1, 0)]
        return a0
    return M[rows]


class Problem:
    """The data of one diagnosis: the fit recording's chain, its measured ``y`` and the rows that
    may be used to fit (``rows``)."""

    def __init__(self, chain: Chain, y: np.ndarray, w0: np.ndarray):
        self.chain, self.y, self.w0 = chain, y, np.asarray(w0, float)
        self.T = float(chain.t[-1] - chain.t[0])
        self.taus = creep_taus(chain.dt, self.T)
        self.period = chain.model.encoder.signal_period
        self.wscale = float(np.ptp(y)) / (float(np.ptp(chain.v)) or 1.0) or 1.0
        self.select: np.ndarray | None = None  # rows on which the ridge is chosen
        self.at_rest: AtRest | None = None  # where the input rests in the fit rows (set by the search)
        # the noise floor [m] and the share of the gap above it a correction must close: a form's
        # higher order is kept when it pays on the select rows (set by the search)
        self.floor: float | None = None
        self.min_shrink = 0.05

    def _creep_columns(self, ch: Chain, by_position: bool = False) -> np.ndarray:
        """The creep modes' responses to the voltage, or (``by_position``) to the model's PI output
        (its weights: the gains are a share of the position, the weights refitted beside them)."""
        key = ("creep", tuple(self.taus), by_position)
        if key not in ch.columns:
            if by_position:
                x = ch.plays @ self.w0
                modes = [Creep(gains=[1.0], taus=[tau], by_position=1.0) for tau in self.taus]
                ch.columns[key] = np.column_stack([m.apply(ch.t, ch.v, x) - x for m in modes])
            else:
                z = np.zeros_like(ch.v)
                ch.columns[key] = np.column_stack(
                    [Creep(gains=[1.0], taus=[tau]).apply(ch.t, ch.v, z) for tau in self.taus]
                )
        return ch.columns[key]

    def _lsq(
        self, M: np.ndarray, yt: np.ndarray, lb: np.ndarray, k_w: int, ridge: float, w0: np.ndarray
    ) -> tuple[np.ndarray, float, int]:
        """Bounded least squares of ``yt`` on the columns ``M`` and a constant, the first ``k_w``
        columns the weights (pulled towards ``w0``, the model's, by ``ridge``); ``lb``: lower bounds of the
        coefficients, the constant's last. Returned: the coefficients, the residual's sum of
        squares and the number of weights these rows never move."""
        At = np.hstack([M, np.ones((M.shape[0], 1))])
        scale = np.linalg.norm(At, axis=0)
        # a play operator these rows never move (its threshold above what the input reaches): its
        # weight is not identified here, and stays the model's whatever the ridge (zeroed, the
        # corrected model would fail wherever another recording reaches that operator)
        unmoved = scale <= 1e-12 * scale.max()
        scale[unmoved] = 1.0
        As = At / scale
        lbs = lb * scale
        # the normal equations with a light ridge pulling the weights towards the model's (a weight
        # the fit data hardly excite stays where it was); their Cholesky factor R turns the bounded
        # problem into a small one: |R x - c|^2
        H = As.T @ As
        g = As.T @ yt
        Hr = H.copy()
        gr = g.copy()
        n_unmoved = 0
        if k_w:
            pull = np.where(unmoved[:k_w], 1.0, ridge)
            Hr[np.arange(k_w), np.arange(k_w)] += pull
            gr[:k_w] += pull * w0 * scale[:k_w]
            n_unmoved = int(np.count_nonzero(unmoved[:k_w]))
        Hr[np.diag_indices_from(Hr)] += 1e-10 * np.trace(Hr)
        R = np.linalg.cholesky(Hr).T
        c = np.linalg.solve(R.T, gr)
        x = np.linalg.solve(R, c)
        if np.any(x < lbs):
            x = lsq_linear(R, c, bounds=(lbs, np.inf), method="bvls").x
        sse = float(yt @ yt - 2 * x @ g + x @ H @ x)
        return x / scale, sse, n_unmoved

    # ---------------------------------------------------------------- one linear solve
    def solve(
        self,
        names: frozenset,
        theta: dict,
        rows: np.ndarray,
        prev: np.ndarray | None = None,
        ridge: float = RIDGE,
    ) -> Fit:
        """Fit the linear part of candidate ``names`` at nonlinear parameters ``theta`` on ``rows``.
        ``prev``: a previous chain prediction (no offset), to linearise asymmetry and encoder error."""
        chain = self.chain
        bw = _lowpass(theta["bandwidth"]) if "bandwidth" in theta else None
        ch = chain.with_bandwidth(bw)
        t, v, dt = ch.t, ch.v, ch.dt
        r_grid, w0 = ch.r, self.w0
        if "thresholds" in theta:  # a denser grid, the model's weights on its own thresholds
            r_grid = ch.dense_grid(int(theta["thresholds"]["n"]))
            w0 = np.zeros(r_grid.size)
            w0[np.searchsorted(r_grid, ch.r)] = self.w0
        if "rate_dependence" in theta:
            state = None if ch.state is None else np.interp(r_grid, ch.r, ch.state)
            P = rate_plays(t, v, r_grid, **theta["rate_dependence"], state=state)
        elif "thresholds" in theta:
            P = ch.plays_for(r_grid)
        else:
            P = ch.plays
        free_w = "weights" in names or "thresholds" in names
        cols_in = [P] if free_w else [(P @ self.w0)[:, None]]
        groups: list[tuple[str, int]] = [("w", P.shape[1] if free_w else 0)]
        if not free_w:
            groups = [("w_fixed", 1)]
        by_position = bool(theta.get("creep", {}).get("by_position", 0.0))
        if "creep" in names:
            C = self._creep_columns(ch, by_position)
            cols_in.append(C)
            groups.append(("creep", C.shape[1]))
        levels: list[float] = []  # the dead zones' positions, when asymmetry is fitted
        if "asymmetry" in names and prev is not None:
            lo, hi = float(np.min(prev)), float(np.max(prev))
            knots = int((theta.get("asymmetry") or {}).get("knots", ASYMMETRY_KNOTS[0]))
            levels = [lo + (i + 1) / (knots + 1) * (hi - lo) for i in range(knots)]
            ypi = prev  # the position before the output stage, approximately
            cols_in.append(np.column_stack([np.maximum(ypi - d, 0.0) for d in levels]))
            groups.append(("asymmetry", knots))
        if len(cols_in) == 1:
            M = cols_in[0]
        elif "rate_dependence" in theta or levels:
            M = np.hstack(cols_in)
        else:  # the same columns for every grid point of a delay, resonance or bandwidth: built once
            key = ("stack", free_w, "creep" in names, by_position, r_grid.tobytes())
            if key not in ch.columns:
                ch.columns[key] = np.hstack(cols_in)
            M = ch.columns[key]
        # only the rows that enter the solve are built: row i of the chain is row i - lag of the
        # output (``Chain.shift``), which is the delayed output stage's (``_output_filter``); with a
        # drift, the rows at rest too (after them), where its rate can be read apart from the loop
        rest = self.at_rest if "drift" in names and self.at_rest is not None else None
        rest = rest if rest is not None and rest.rows.size else None
        out_rows = rows if rest is None else np.concatenate([rows, rest.rows])
        src = np.maximum(out_rows - ch.lag, 0)
        M = _output_filter(theta, dt, M, src)
        extra = []
        if "drift" in names:
            order = int(theta.get("drift", {}).get("order", 1))
            tau = (t - t[0])[src]
            extra.append(("drift", np.column_stack([tau, shape_columns(tau, order, self.T)])))
        if "encoder_error" in names and prev is not None:
            order = int(theta.get("encoder_error", {}).get("order", 2))
            extra.append(("encoder_error", InterpolationError.columns(prev[src], self.period, order)))
        for g, E in extra:
            groups.append((g, E.shape[1]))
        if extra:
            M = np.hstack([M, *(E for _, E in extra)])
        yt = self.y[out_rows]
        if not free_w:
            yt = yt - M[:, 0]
            M = M[:, 1:]
            groups = groups[1:]
        k_w = P.shape[1] if free_w else 0
        lb = np.full(M.shape[1] + 1, -np.inf)
        if free_w:
            lb[:k_w] = 0.0
            lb[0] = 1e-4 * self.wscale  # w1 > 0: the inverse needs a positive first slope
        i0 = 0
        for g, k in groups:
            if g == "creep":  # creep relaxes towards the input: non-negative gains on every mode
                lb[i0 : i0 + k] = 0.0
            i0 += k
        n = rows.size
        sol, sse, n_unmoved = self._lsq(M[:n], yt[:n], lb, k_w, ridge, w0)
        read_at_rest = False
        if rest is not None:
            # the drift fitted with the rest is the efficient estimate while the loop's form is
            # right; where it leaves a trend at rest (no PI of any grid moves there) that is both
            # real and not small beside the rate the rests show (a drift of another form than a
            # ramp leaves a little), the loop's misfit has taken part of the ramp, and the drift is
            # then the rate the rests show
            j = sum(k for g, k in groups[: [g for g, _ in groups].index("drift")])
            left, se = rest.trend(yt[n:] - M[n:] @ sol[:-1])
            if abs(left) > max(Z_REST * se, REST_SHARE * abs(sol[j] + left)):
                s_M, s_y = rest.slope(M[n:]), float(rest.slope(yt[n:]))  # each column's rate at rest
                keep = np.arange(M.shape[1]) != j
                ramp = M[:n, j]
                Mc = M[:n][:, keep] - np.outer(ramp, s_M[keep])
                sol_c, sse, n_unmoved = self._lsq(Mc, yt[:n] - s_y * ramp, np.delete(lb, j), k_w, ridge, w0)
                sol = np.insert(sol_c, j, s_y - float(s_M[keep] @ sol_c[:-1]))
                read_at_rest = True
        # the effect objects from the coefficients
        i = 0
        weights = self.w0
        effects: list[Effect] = []
        for g, k in groups:
            c = sol[i : i + k]
            i += k
            if g == "w":
                weights = c.copy()
            elif g == "creep":
                effects.append(
                    Creep(gains=[float(x) for x in c], taus=list(self.taus), by_position=float(by_position))
                )
            elif g == "asymmetry":
                effects.append(Asymmetry(levels=list(levels), gains=[float(x) for x in c]))
            elif g == "drift":
                effects.append(
                    Drift(
                        rate=float(c[0]),
                        offset=0.0,
                        shape=[float(x) for x in c[1:]],
                        span=self.T if k > 1 else 0.0,
                    )
                )
            elif g == "encoder_error":
                effects.append(InterpolationError.from_coefficients(c, self.period))
        if "dynamics" in theta:
            effects.append(Dynamics(**theta["dynamics"]))
        if "delay" in theta:
            effects.append(Delay(**theta["delay"]))
        if "rate_dependence" in theta:
            effects.append(RateDependence(**theta["rate_dependence"]))
        # the parameters: the linear ones, and the nonlinear ones (the dense grid's count is fixed by
        # its columns, counted there)
        n_par = (
            int(sum(k for _, k in groups)) - n_unmoved + sum(len(theta[k]) for k in theta if k not in ORDERS)
        )
        fit = Fit(names, np.asarray(weights, float), effects, float(sol[-1]), theta, n_par, bw)
        if "thresholds" in theta:
            fit.thresholds = r_grid
        fit.sse = max(sse, 0.0)
        fit.ridge = ridge
        fit.drift_at_rest = read_at_rest
        return fit

    @staticmethod
    def sse_linear(fit: Fit, rows: np.ndarray) -> float:
        return fit.sse

    def finish(self, fit: Fit, rows: np.ndarray) -> Fit:
        """The chain's own prediction for ``fit`` and its offset on ``rows``."""
        y = fit.predict(self.chain)
        fit.offset = float(np.mean(self.y[rows] - y[rows]))
        fit.pred = y + fit.offset
        return fit

    # ---------------------------------------------------------------- one candidate
    def fit(
        self,
        names: frozenset,
        rows: np.ndarray,
        fixed_theta: dict,
        hint: dict | None = None,
        start: dict | None = None,
        ridge: float | None = None,
    ) -> Fit:
        """Fit candidate ``names``: the nonlinear parameters of names not in ``fixed_theta`` by a
        grid (or from ``start``) and a local refinement, the linear part at each point."""
        names = frozenset(names)
        theta = {k: v for k, v in fixed_theta.items() if k in names}
        search = [k for k in names if k in NONLINEAR and k not in theta]
        needs_prev = bool({"asymmetry", "encoder_error"} & names)
        if "drift" in names and "drift" not in theta:
            # the drift's degree in time: the data choose it on the select rows (``_order``)
            coarse0 = rows[:: max(1, rows.size // 8000)]
            found = [{"order": k} for k in range(1, DRIFT_ORDER_MAX + 1)]
            theta["drift"] = self._order(names, theta, "drift", found, coarse0)
        if "encoder_error" in names and "encoder_error" not in theta:
            coarse0 = rows[:: max(1, rows.size // 8000)]
            found = [{"order": k} for k in range(2, ENCODER_ORDER_MAX + 1)]
            theta["encoder_error"] = self._order(
                names, theta, "encoder_error", found, coarse0, needs_prev=True
            )
        if "creep" in names and "creep" not in theta:
            # what the creep follows, the voltage or the position: the data choose on the select
            # rows (``_order``: the position's kept when it pays beyond the voltage's)
            coarse0 = rows[:: max(1, rows.size // 8000)]
            drives: list[dict] = [{"by_position": 0.0}, {"by_position": 1.0}]
            theta["creep"] = self._order(names, theta, "creep", drives, coarse0)
        if "thresholds" in names and "thresholds" not in theta:
            # the denser grid's operator count: the data choose it on the select rows (``_order``)
            counts = [k for k in DENSE_COUNTS if k > self.chain.r.size] or [2 * self.chain.r.size]
            coarse0 = rows[:: max(1, rows.size // 8000)]
            theta["thresholds"] = self._order(names, theta, "thresholds", [{"n": k} for k in counts], coarse0)
        # the grid and its refinement on every k-th row (the cost landscape is the same)
        coarse = rows[:: max(1, rows.size // 8000)]
        for name in search:
            # the grid always: an effect added beside others (a delay beside a rate dependence that
            # has taken part of the lag) is rarely where it was fitted alone; ``start`` is one more point
            grid = theta_grid(name, self.chain, hint or {})
            if not grid:  # only a rate law; it cannot vary over one rate
                raise ValueError(
                    "the recording moves at about one rate: a rate dependence cannot be told apart "
                    "from a weight error on it"
                )
            rows_grid, n_refine = coarse, 2
            if start and name in start:
                # beside others: the grid on fewer rows, its best and the single fit's refined
                rows_grid, n_refine = rows[:: max(1, rows.size // 2000)], 1
            # a form of several orders (the amplifier's one or two poles): each searched apart, the
            # higher kept when it pays on the select rows (``_order``); beside others, the order the
            # effect took alone
            orders: dict[int, list[dict]] = {}
            for th in grid:
                orders.setdefault(len(th), []).append(th)
            if start and name in start and len(start[name]) in orders:
                orders = {len(start[name]): orders[len(start[name])]}
            found = []
            for grid_k in orders.values():
                ranked = [(self.solve(names, {**theta, name: th}, rows_grid).sse, th) for th in grid_k]
                ranked.sort(key=lambda x: x[0])
                starts = [th for _, th in ranked[:n_refine]]
                if start and name in start and len(start[name]) == len(grid_k[0]):
                    starts.append(start[name])
                best, best_sse = None, math.inf
                for th0 in starts:
                    sse0 = self.solve(names, {**theta, name: th0}, coarse).sse
                    if sse0 < best_sse:
                        best, best_sse = th0, sse0
                for th0 in starts:
                    th1, sse1 = self._refine(names, theta, [name], {name: th0}, coarse)
                    if sse1 < best_sse:
                        best, best_sse = th1[name], sse1
                assert best is not None, "a grid of at least one point"
                found.append(best)
            theta[name] = self._order(names, theta, name, found, coarse)
        nonlinear = sorted(k for k in names if k in NONLINEAR)
        if search and len(nonlinear) >= 2:
            # the nonlinear parameters of every effect refined together: the one already in gives
            # back what the new one explains better (a joint re-identification, not a stacking);
            # from two starts: the set's own with the new one searched beside it, and the new one
            # as fitted alone with the set's searched again beside it (which of two near-equivalent
            # forms, a lag of the material or of the output, takes the common part)
            starts = [dict(theta)]
            held = [k for k in nonlinear if k not in search]
            if start and held and all(k in start for k in search):
                sparse = rows[:: max(1, rows.size // 2000)]
                other = {k: start[k] for k in search}
                for k in held:
                    grid = theta_grid(k, self.chain, hint or {}) + [theta[k]]

                    def cost(th: dict, k: str = k) -> float:
                        return self.solve(names, {**theta, **other, k: th}, sparse).sse

                    other[k] = min(grid, key=cost)
                starts.append({**theta, **other})
            best_th, best_sse = theta, self.solve(names, theta, coarse).sse
            for th0 in starts:
                th1, sse1 = self._refine(names, th0, nonlinear, {k: th0[k] for k in nonlinear}, coarse)
                if sse1 < best_sse:
                    best_th, best_sse = {**th0, **th1}, sse1
            theta = dict(best_th)
        # the ridge (model order of the weights): given, or chosen on the select rows
        choices = [ridge] if ridge is not None else ([RIDGE, 0.0] if self.select is not None else [RIDGE])
        best_fit, best_rms = None, math.inf
        for rg in choices:
            fit = self.solve(names, theta, rows, ridge=rg)
            if needs_prev:
                for _ in range(2):
                    prev = self.finish(fit, rows).pred - fit.offset
                    fit = self.solve(names, theta, rows, prev=prev, ridge=rg)
            fit = self.finish(fit, rows)
            if len(choices) == 1:
                return fit
            r = self.y[self.select] - fit.pred[self.select]
            if float(r @ r) < best_rms:
                best_fit, best_rms = fit, float(r @ r)
        # None only when both select residuals are NaN (a fit that diverged)
        assert best_fit is not None, "no finite select residual for any ridge"
        return best_fit

    def asymmetry_knots(self, names: frozenset, rows: np.ndarray, theta: dict) -> dict:
        """The dead zones of a chosen asymmetry: of ``ASYMMETRY_KNOTS``, the finest whose extra
        gains pay on the select rows fitted on ``rows`` (``_order``), at the chosen model's other
        parameters ``theta``."""
        th = {k: v for k, v in theta.items() if k in names and k != "asymmetry"}
        found = [{"knots": k} for k in ASYMMETRY_KNOTS]
        return self._order(names, th, "asymmetry", found, rows[:: max(1, rows.size // 8000)], needs_prev=True)

    def _order(
        self,
        names: frozenset,
        theta: dict,
        name: str,
        found: list[dict],
        rows: np.ndarray,
        needs_prev: bool = False,
    ) -> dict:
        """Of ``name``'s best parameters of each order (``found``, lowest first), the highest whose
        extra parameters pay on the select rows as an effect must (``real_and_matters``); the
        lowest without select rows. ``needs_prev``: a form linearised at the prediction (the
        encoder's harmonics), solved twice more from it."""
        best = found[0]
        if self.select is None or self.floor is None or len(found) == 1:
            return best
        sel = self.select

        def resid(th: dict) -> np.ndarray:
            fit = self.finish(self.solve(names, {**theta, name: th}, rows), rows)
            for _ in range(2 if needs_prev else 0):
                prev = fit.pred - fit.offset
                fit = self.finish(self.solve(names, {**theta, name: th}, rows, prev=prev), rows)
            return self.y[sel] - fit.pred[sel]

        r_best = resid(best)
        for th in found[1:]:
            r = resid(th)
            if real_and_matters(r_best, r, self.floor, self.min_shrink):
                best, r_best = th, r
        return best

    def _refine(
        self,
        names: frozenset[str],
        theta: dict,
        which: list[str],
        th0: dict[str, dict[str, float]],
        rows: np.ndarray,
    ) -> tuple[dict[str, dict[str, float]], float]:
        """Nelder-Mead on the nonlinear parameters of the effects ``which`` (from ``th0``), the
        others of ``theta`` held; the linear part solved at each point."""
        keys = [(name, k) for name in which for k in th0[name]]
        dt = self.chain.dt
        fs = 1.0 / dt

        lags = {"T": DELAY_MAX, "tau": TAU_MAX}  # the lags, in samples: linear, not in logs, from 0

        def to_x(th: dict[str, dict[str, float]]) -> np.ndarray:
            return np.array([th[n][k] / dt if k in lags else math.log(max(th[n][k], 1e-12)) for n, k in keys])

        def from_x(x: np.ndarray) -> dict[str, dict[str, float]]:
            th: dict[str, dict[str, float]] = {n: {} for n in which}
            for (name, k), xi in zip(keys, x, strict=True):
                if k in lags:
                    th[name][k] = min(max(float(xi * dt), 0.0), lags[k] * dt)
                    continue
                val = float(math.exp(xi))
                lo, hi = _BOUNDS[name].get(k, (None, None))
                if k == "f_n" or k == "f_c":
                    val = min(val, F_MAX * fs)
                if lo is not None:
                    val = max(val, lo)
                if hi is not None:
                    val = min(val, hi)
                th[name][k] = val
            return th

        def cost(x: np.ndarray) -> float:
            th = from_x(x)
            if "rate_dependence" in th and not varies_with_rate(th["rate_dependence"], self.chain.rates):
                return math.inf  # no longer a rate dependence (``RATE_CONTRAST``)
            try:
                f = self.solve(names, {**theta, **th}, rows)
            except ValueError:
                return math.inf
            return self.sse_linear(f, rows)

        x0 = to_x(th0)
        step = np.array([{"T": 0.3, "tau": 0.05}.get(k, 0.15) for _, k in keys])
        simplex = np.vstack([x0] + [x0 + np.eye(len(keys))[i] * step[i] for i in range(len(keys))])
        res = minimize(
            cost, x0, method="Nelder-Mead", options={"maxfev": 30 * len(keys), "initial_simplex": simplex}
        )
        return from_x(res.x), float(res.fun)

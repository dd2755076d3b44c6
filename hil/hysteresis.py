"""Prandtl-Ishlinskii hysteresis, its hybrid-MEM form and its exact inverse.

Strijbosch, Tiels, Oomen: play operator eq. (7), PI model eq. (6), hybrid-MEM element (Lemma 3,
Theorem 4, eq. (18)-(20)) and the feedforward of Theorem 6 (eq. (21)-(24)).

Units: the input ``u`` is in volts, the output ``y`` in metres, thresholds ``r`` in volts and
weights ``w`` in metres per volt. Nothing here depends on the units, only on their consistency.

The state of a PI model is the vector of play outputs ``x`` (in input units). The momentum of the
hybrid-MEM element after a reset is ``p = u - x`` (eq. (16)), so either describes the memory.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.jit import njit

__all__ = [
    "play",
    "PrandtlIshlinskii",
    "HybridMEM",
    "InverseFeedforward",
    "check_thresholds",
    "check_inverse_model",
    "virgin_state",
]

FloatArray = NDArray[np.float64]


# --------------------------------------------------------------------------- validation


def check_thresholds(thresholds: ArrayLike, weights: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Return thresholds and weights as float arrays, or raise ``ValueError`` naming the fault."""
    r = np.asarray(thresholds, dtype=float).ravel()
    w = np.asarray(weights, dtype=float).ravel()
    if r.size == 0:
        raise ValueError("a Prandtl-Ishlinskii model needs at least one play operator")
    if r.size != w.size:
        raise ValueError(f"{r.size} thresholds but {w.size} weights: the lengths must match")
    if not np.all(np.isfinite(r)):
        raise ValueError(f"thresholds must be finite, got {r.tolist()}")
    if not np.all(np.isfinite(w)):
        raise ValueError(f"weights must be finite, got {w.tolist()}")
    if np.any(r < 0):
        raise ValueError(f"thresholds must be non-negative, got {r.tolist()}")
    if np.any(np.diff(r) <= 0):
        raise ValueError(f"thresholds must be strictly increasing (sorted, no repeats), got {r.tolist()}")
    return r, w


def check_inverse_model(r: FloatArray, w: FloatArray) -> None:
    """Refuse a model that Theorem 6 cannot invert uniquely.

    Assumption 5 asks ``r_1 = 0``; a unique inverse also needs every branch slope
    ``w_1 + ... + w_k`` to be positive (all weights positive is the paper's case; zero weights
    from a non-negative fit are allowed while the partial sums stay positive).
    """
    if r[0] != 0.0:
        raise ValueError(
            f"Assumption 5 broken: the lowest threshold r_1 must be 0, got {float(r[0]):g}; "
            "without it the model has a dead zone and no unique inverse"
        )
    if not w[0] > 0:
        raise ValueError(f"the first weight w_1 must be positive for a unique inverse, got {float(w[0]):g}")
    partial = np.cumsum(w)
    if np.any(partial <= 0):
        k = int(np.argmax(partial <= 0)) + 1
        raise ValueError(
            f"the branch slope w_1 + ... + w_{k} = {float(partial[k - 1]):g} is not positive: "
            "the model is not invertible"
        )


def virgin_state(u0: float, r: FloatArray) -> FloatArray:
    """Play outputs at the paper's initial condition ``max(u0 - r, min(u0 + r, 0))``."""
    out: FloatArray = np.maximum(u0 - r, np.minimum(u0 + r, 0.0))
    return out


# --------------------------------------------------------------------------- kernels


@njit(cache=True, nogil=True, inline="always")
def clamp(x: float, lo: float, hi: float) -> float:  # pragma: no cover - compiled
    """The play operator's update ``max(lo, min(hi, x))`` with ``lo = u - r``, ``hi = u + r``."""
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


@njit(cache=True, nogil=True)
def _play_kernel(
    u: FloatArray, r: FloatArray, x: FloatArray, out: FloatArray
) -> None:  # pragma: no cover - compiled
    """Play operators eq. (7) over samples; ``x`` (N,) is updated in place, ``out`` (n, N)."""
    n = u.shape[0]
    N = r.shape[0]
    for k in range(n):
        uk = u[k]
        for j in range(N):
            xj = clamp(x[j], uk - r[j], uk + r[j])
            x[j] = xj
            out[k, j] = xj


@njit(cache=True, nogil=True)
def _pi_kernel(
    u: FloatArray, r: FloatArray, w: FloatArray, x: FloatArray, out: FloatArray
) -> None:  # pragma: no cover - compiled
    """PI model eq. (6): ``out[k] = sum_j w_j x_j``; ``x`` (N,) updated in place."""
    n = u.shape[0]
    N = r.shape[0]
    for k in range(n):
        uk = u[k]
        acc = 0.0
        for j in range(N):
            xj = clamp(x[j], uk - r[j], uk + r[j])
            x[j] = xj
            acc += w[j] * xj
        out[k] = acc


@njit(cache=True, nogil=True)
def _inverse_kernel(
    yd: FloatArray,
    r: FloatArray,
    w: FloatArray,
    state: FloatArray,
    u_min: float,
    u_max: float,
    out: FloatArray,
) -> int:  # pragma: no cover - compiled
    """Sample-exact inverse of the PI model along its piecewise-linear branches.

    ``state`` is ``[u, x_1..x_N]`` and is updated in place. Each sample walks from the current
    input along the branch in the direction of the target, switching slope at every breakpoint
    where one more play operator is dragged along, until the PI output equals ``yd[k]``.
    Returns the number of samples clipped to ``[u_min, u_max]``.
    """
    n = yd.shape[0]
    N = r.shape[0]
    clipped = 0
    for k in range(n):
        u = state[0]
        y = 0.0
        for j in range(N):
            y += w[j] * state[1 + j]
        target = yd[k]
        dy = target - y
        if dy != 0.0:
            up = dy > 0.0
            # walk the branch: slope = sum of weights of dragged operators
            while True:
                slope = 0.0
                nxt = np.inf
                for j in range(N):
                    xj = state[1 + j]
                    if up:
                        b = xj + r[j]  # input at which operator j is dragged upward
                        if u >= b:
                            slope += w[j]
                        elif b < nxt:
                            nxt = b
                    else:
                        b = xj - r[j]
                        if u <= b:
                            slope += w[j]
                        elif -b < nxt:
                            nxt = -b
                if up:
                    u_end = nxt
                    y_end = y + slope * (u_end - u)
                    if y_end >= target or nxt == np.inf:
                        u = u + (target - y) / slope
                        break
                else:
                    u_end = -nxt
                    y_end = y - slope * (u - u_end)
                    if y_end <= target or nxt == np.inf:
                        u = u - (y - target) / slope
                        break
                u = u_end
                y = y_end
            if u > u_max:
                u = u_max
                clipped += 1
            elif u < u_min:
                u = u_min
                clipped += 1
        for j in range(N):
            state[1 + j] = clamp(state[1 + j], u - r[j], u + r[j])
        state[0] = u
        out[k] = u
    return clipped


@njit(cache=True, nogil=True)
def _euler_kernel(
    yd: FloatArray,
    r: FloatArray,
    w: FloatArray,
    state: FloatArray,
    u_min: float,
    u_max: float,
    out: FloatArray,
) -> int:  # pragma: no cover - compiled
    """Forward Euler of eq. (21)-(24); ``state`` is ``[u, y_d_prev, dir, p_1..p_N]``."""
    n = yd.shape[0]
    N = r.shape[0]
    clipped = 0
    for k in range(n):
        u = state[0]
        dyd = yd[k] - state[1]
        direction = state[2]
        if dyd != 0.0:
            sgn = 1.0 if dyd > 0.0 else -1.0
            if sgn != direction:  # start of a monotone interval: reset f, eq. (24)
                for j in range(N):
                    pj = state[3 + j]
                    if pj <= -r[j]:
                        pj = -r[j]
                    elif pj >= r[j]:
                        pj = r[j]
                    state[3 + j] = pj
                state[2] = sgn
            M = 0.0
            for j in range(N):
                pj = state[3 + j]
                if not (-r[j] < pj < r[j]):
                    M += w[j]
            du = dyd / M
            u_new = u + du
            if u_new > u_max:
                u_new = u_max
                clipped += 1
            elif u_new < u_min:
                u_new = u_min
                clipped += 1
            du = u_new - u
            for j in range(N):
                state[3 + j] += du
            u = u_new
        state[0] = u
        state[1] = yd[k]
        out[k] = u
    return clipped


def warm_up() -> None:
    """Compile (or load from the cache) every kernel now, so that a real-time loop never pays for
    it on its first ticks."""
    r, w = np.array([0.0, 1.0]), np.array([1.0, 1.0])
    u = np.array([0.0, 0.5])
    _play_kernel(u, r, np.zeros(2), np.empty((2, 2)))
    _pi_kernel(u, r, w, np.zeros(2), np.empty(2))
    _inverse_kernel(u, r, w, np.zeros(3), -np.inf, np.inf, np.empty(2))
    _euler_kernel(u, r, w, np.zeros(5), -np.inf, np.inf, np.empty(2))


def _as_input(u: ArrayLike) -> FloatArray:
    a: FloatArray = np.ascontiguousarray(u, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"expected a 1-D sampled signal, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("the signal contains NaN or infinite samples")
    return a


# --------------------------------------------------------------------------- play and PI


def play(u: ArrayLike, r: float, y0: float | None = None) -> FloatArray:
    """Play operator ``H_r`` of eq. (7) over a sampled input.

    ``y0`` is the output before the first sample; ``None`` takes the paper's initial condition
    ``y(t0) = max(u(0) - r, min(u(0) + r, 0))``.
    """
    a = _as_input(u)
    if not (np.isfinite(r) and r >= 0):
        raise ValueError(f"the threshold r must be finite and non-negative, got {r!r}")
    rr = np.array([float(r)])
    if a.size == 0:
        return np.empty(0)
    x = virgin_state(a[0], rr) if y0 is None else np.array([float(y0)])
    out = np.empty((a.size, 1))
    _play_kernel(a, rr, x, out)
    y: FloatArray = out[:, 0]
    return y


class PrandtlIshlinskii:
    """Prandtl-Ishlinskii model eq. (6): ``y = sum_j w_j H_{r_j}(u)``.

    ``thresholds`` r_j [V], non-negative and strictly increasing; ``weights`` w_j [m/V].
    The state is the vector of play outputs ``x`` [V]; ``None`` means the virgin state, in which
    the first sample sets ``x = max(u0 - r, min(u0 + r, 0))``.
    """

    def __init__(self, thresholds: Sequence[float] | ArrayLike, weights: Sequence[float] | ArrayLike):
        self.thresholds, self.weights = check_thresholds(thresholds, weights)
        self._x: FloatArray | None = None
        self._buf_u = np.empty(1)
        self._buf_y = np.empty(1)

    def __repr__(self) -> str:
        return f"PrandtlIshlinskii({self.thresholds.tolist()!r}, {self.weights.tolist()!r})"

    @property
    def n_operators(self) -> int:
        """Number of play operators ``N``."""
        return int(self.thresholds.size)

    @property
    def state(self) -> FloatArray | None:
        """Play outputs ``x`` [V] (a copy), or ``None`` in the virgin state."""
        return None if self._x is None else self._x.copy()

    @state.setter
    def state(self, x: ArrayLike | None) -> None:
        if x is None:
            self._x = None
            return
        a = np.array(x, dtype=float).ravel()
        if a.size != self.n_operators or not np.all(np.isfinite(a)):
            raise ValueError(f"state must be {self.n_operators} finite play outputs, got {x!r}")
        self._x = a

    def reset(self) -> None:
        """Back to the virgin state."""
        self._x = None

    def output(self) -> float:
        """Current output ``sum_j w_j x_j`` [m] (0 in the virgin state)."""
        return 0.0 if self._x is None else float(self.weights @ self._x)

    @overload
    def simulate(
        self, u: ArrayLike, state: ArrayLike | None = ..., *, return_state: Literal[False] = ...
    ) -> FloatArray: ...

    @overload
    def simulate(
        self, u: ArrayLike, state: ArrayLike | None = ..., *, return_state: Literal[True]
    ) -> tuple[FloatArray, FloatArray | None]: ...

    def simulate(
        self, u: ArrayLike, state: ArrayLike | None = None, *, return_state: bool = False
    ) -> FloatArray | tuple[FloatArray, FloatArray | None]:
        """Output [m] for the input samples ``u`` [V], from ``state`` (default: virgin).

        With ``return_state=True`` also the play outputs after the last sample (as scipy's
        ``lfilter`` returns ``zf``), to continue with ``simulate(u2, state=x)``; ``None`` (still
        virgin) for an empty ``u`` from the virgin state. Does not touch the streaming state of
        ``step``.
        """
        a = _as_input(u)
        x: FloatArray | None = None if state is None else np.array(state, float)
        if a.size == 0:
            out: FloatArray = np.empty(0)
        else:
            if x is None:
                x = virgin_state(a[0], self.thresholds)
            elif x.shape != self.thresholds.shape:  # the kernel writes it in place, unchecked
                raise ValueError(f"a state of {x.size} play operators for {self.n_operators}")
            out = np.empty(a.size)
            _pi_kernel(a, self.thresholds, self.weights, x, out)
        return (out, x) if return_state else out

    def plays(self, u: ArrayLike, state: ArrayLike | None = None) -> FloatArray:
        """Outputs of every play operator [V], shape ``(len(u), N)`` (``(0, N)`` for no samples)."""
        a = _as_input(u)
        out: FloatArray = np.empty((a.size, self.n_operators))
        if a.size:
            x = virgin_state(a[0], self.thresholds) if state is None else np.array(state, float)
            if x.shape != self.thresholds.shape:  # the kernel writes it in place, unchecked
                raise ValueError(f"a start state of {x.size} play operators for {self.n_operators}")
            _play_kernel(a, self.thresholds, x, out)
        return out

    def step(self, u_k: float) -> float:
        """Streaming update for one input sample [V]; returns the output [m]."""
        if self._x is None:
            if not np.isfinite(u_k):
                raise ValueError(f"non-finite input {u_k!r}")
            self._x = virgin_state(float(u_k), self.thresholds)
        self._buf_u[0] = u_k
        _pi_kernel(self._buf_u, self.thresholds, self.weights, self._x, self._buf_y)
        y = self._buf_y[0]
        if y != y:
            raise ValueError(f"non-finite input {u_k!r}")
        return float(y)


# --------------------------------------------------------------------------- hybrid MEM


class HybridMEM:
    """The PI model as one hybrid-MEM element (Lemma 3, Theorem 4).

    Driven by the input rate ``u_m = du/dt``: ``dy/dt = M(p) du/dt`` with the momentum vector
    ``p`` integrating the rate (eq. (9), ``g(u_m) = [u_m ... u_m]``), the mapping ``M`` of
    eq. (18)-(19) and the reset ``f`` of eq. (20) at the start of each monotone interval.
    Between samples the rate is constant, and the output increment is integrated exactly.
    """

    def __init__(self, thresholds: Sequence[float] | ArrayLike, weights: Sequence[float] | ArrayLike):
        self.thresholds, self.weights = check_thresholds(thresholds, weights)
        self.p: FloatArray = np.zeros(self.thresholds.size)
        self.direction = 0.0

    def __repr__(self) -> str:
        return f"HybridMEM({self.thresholds.tolist()!r}, {self.weights.tolist()!r})"

    def M(self, p: ArrayLike | None = None) -> float:
        """Mapping eq. (18): ``sum_j w_j m_j(p)`` with ``m_j = 0`` inside ``(-r_j, r_j)``."""
        p = self.p if p is None else np.asarray(p, float)
        r = self.thresholds
        m = ~((-r < p) & (p < r))
        return float(self.weights @ m)

    def reset_map(self, p: FloatArray) -> FloatArray:
        """Reset ``f`` of eq. (20) (with ``-r_j``, the paper's ``-r`` being a slip)."""
        out: FloatArray = np.clip(p, -self.thresholds, self.thresholds)
        return out

    def simulate(self, u: ArrayLike, y0: float | None = None) -> FloatArray:
        """Output [m] of the element driven by the rate of the sampled input ``u`` [V].

        Starts from the paper's initial condition at ``u[0]``: momentum ``p = u0 - x0``.
        """
        a = _as_input(u)
        r, w = self.thresholds, self.weights
        if a.size == 0:
            return np.empty(0)
        x0 = virgin_state(a[0], r)
        self.p = a[0] - x0
        self.direction = 0.0
        y = float(w @ x0) if y0 is None else float(y0)
        out = np.empty(a.size)
        out[0] = y
        for k in range(1, a.size):
            du = a[k] - a[k - 1]
            if du == 0.0:
                out[k] = y
                continue
            s = 1.0 if du > 0 else -1.0
            if s != self.direction:
                self.p = self.reset_map(self.p)
                self.direction = s
            p0 = self.p
            p1 = p0 + du
            # exact integral of M(p) over the step: the part of [p0, p1] outside (-r_j, r_j)
            if s > 0:
                active = np.maximum(p1 - np.maximum(p0, r), 0.0)
            else:
                active = np.maximum(np.minimum(p0, -r) - p1, 0.0)
            y += s * float(w @ active)
            self.p = p1
            out[k] = y
        return out


# --------------------------------------------------------------------------- inverse


class InverseFeedforward:
    """Feedforward of Theorem 6: the unique inverse of the PI model.

    ``run(y_d) -> u_ff`` and the streaming ``step(y_d_k) -> u_k``. The desired output ``y_d`` is
    in metres, the feedforward input in volts.

    ``method="exact"`` (default) inverts the piecewise-linear PI branch sample by sample, so that
    ``PrandtlIshlinskii(r, w).simulate(run(y_d))`` equals ``y_d`` to rounding for any sampled
    ``y_d``. ``method="euler"`` is the paper's forward Euler of eq. (21)-(24): its error, made in
    the samples that cross a threshold, shrinks in proportion to the step.

    ``u_min``/``u_max`` [V]: a ``y_d`` that needs a voltage outside this range is not reachable; the
    input is clipped to the range, the internal state follows the clipped input (as the actuator
    will), and the number of clipped samples is counted in ``saturated``. With
    ``on_saturation="raise"`` a ``ValueError`` is raised instead, and the state is left as it was
    before the call.

    Initial state (Sec. VI.A): ``u0`` and the momentum ``p0 = u0 - x0`` (default the virgin state
    at ``u0 = 0``, i.e. ``y(0) = 0``); set them with ``set_state``.
    """

    def __init__(
        self,
        thresholds: Sequence[float] | ArrayLike,
        weights: Sequence[float] | ArrayLike,
        *,
        method: str = "exact",
        u_min: float = -math.inf,
        u_max: float = math.inf,
        on_saturation: str = "clip",
    ) -> None:
        self.thresholds, self.weights = check_thresholds(thresholds, weights)
        check_inverse_model(self.thresholds, self.weights)
        if method not in ("exact", "euler"):
            raise ValueError(f"method must be 'exact' or 'euler', got {method!r}")
        if on_saturation not in ("clip", "raise"):
            raise ValueError(f"on_saturation must be 'clip' or 'raise', got {on_saturation!r}")
        if not u_min < u_max:
            raise ValueError(f"need u_min < u_max, got [{u_min}, {u_max}]")
        self.method = method
        self.u_min = float(u_min)
        self.u_max = float(u_max)
        self.on_saturation = on_saturation
        if on_saturation == "raise":  # the hot path of "clip" pays nothing for the guard
            self.step = self._step_guarded  # type: ignore[method-assign]
        self.saturated = 0
        n = self.thresholds.size
        self._exact = np.zeros(1 + n)
        self._euler = np.zeros(3 + n)
        self._buf_in = np.empty(1)
        self._buf_out = np.empty(1)
        self.set_state(0.0)

    def __repr__(self) -> str:
        args = [repr(self.thresholds.tolist()), repr(self.weights.tolist())]
        if self.method != "exact":
            args.append(f"method={self.method!r}")
        if self.u_min != -math.inf:
            args.append(f"u_min={self.u_min!r}")
        if self.u_max != math.inf:
            args.append(f"u_max={self.u_max!r}")
        if self.on_saturation != "clip":
            args.append(f"on_saturation={self.on_saturation!r}")
        return f"InverseFeedforward({', '.join(args)})"

    def set_state(self, u0: float, p0: ArrayLike | None = None) -> None:
        """Set ``u(0)`` [V] and the momentum ``p_ff(0)`` [V] (default: virgin state at ``u0``)."""
        r, w = self.thresholds, self.weights
        if not np.isfinite(u0):
            raise ValueError(f"u0 must be finite, got {u0!r}")
        p = u0 - virgin_state(u0, r) if p0 is None else np.asarray(p0, float).ravel()
        if p.size != r.size or not np.all(np.isfinite(p)):
            raise ValueError(f"p0 must be {r.size} finite momenta, got {p0!r}")
        x = u0 - np.clip(p, -r, r)
        self._exact[0] = u0
        self._exact[1:] = x
        self._euler[0] = u0
        self._euler[1] = float(w @ x)
        self._euler[2] = 0.0
        self._euler[3:] = p

    @property
    def u(self) -> float:
        """Current feedforward input [V]."""
        return float(self._exact[0] if self.method == "exact" else self._euler[0])

    @property
    def momentum(self) -> FloatArray:
        """Current momentum ``p_ff`` [V]."""
        p: FloatArray = self._exact[0] - self._exact[1:] if self.method == "exact" else self._euler[3:].copy()
        return p

    def output(self) -> float:
        """PI output [m] the feedforward believes it produces now."""
        if self.method == "exact":
            return float(self.weights @ self._exact[1:])
        return float(self._euler[1])

    def _kernel(self, yd: FloatArray, out: FloatArray) -> int:
        if self.method == "exact":
            args = (yd, self.thresholds, self.weights, self._exact)
            return int(_inverse_kernel(*args, self.u_min, self.u_max, out))
        return int(_euler_kernel(yd, self.thresholds, self.weights, self._euler, self.u_min, self.u_max, out))

    def run(self, y_d: ArrayLike) -> FloatArray:
        """Feedforward input [V] for the desired output samples ``y_d`` [m], continuing the state."""
        yd = _as_input(y_d)
        out: FloatArray = np.empty(yd.size)
        if yd.size:
            saved = self._save() if self.on_saturation == "raise" else None
            n = self._kernel(yd, out)
            if n and saved is not None:
                self._restore(saved)
            self._account(n)
        return out

    def step(self, y_d_k: float) -> float:
        """Streaming form of ``run`` for one sample."""
        if y_d_k != y_d_k or y_d_k in (np.inf, -np.inf):
            raise ValueError(f"non-finite desired output {y_d_k!r}")
        self._buf_in[0] = y_d_k
        n = self._kernel(self._buf_in, self._buf_out)
        if n:
            self._account(n)
        return float(self._buf_out[0])

    def _step_guarded(self, y_d_k: float) -> float:
        """``step`` for ``on_saturation="raise"``: the state is put back before the error."""
        saved = self._save()
        try:
            return InverseFeedforward.step(self, y_d_k)
        except ValueError:
            self._restore(saved)
            raise

    def _save(self) -> tuple[FloatArray, FloatArray]:
        return self._exact.copy(), self._euler.copy()

    def _restore(self, saved: tuple[FloatArray, FloatArray]) -> None:
        self._exact[:] = saved[0]
        self._euler[:] = saved[1]

    def _account(self, n_clipped: int) -> None:
        if n_clipped and self.on_saturation == "raise":
            raise ValueError(
                f"{n_clipped} samples of y_d need a voltage outside [{self.u_min}, {self.u_max}] V"
            )
        self.saturated += n_clipped

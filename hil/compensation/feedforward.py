"""The augmented feedforward: the exact PI inverse composed with the inverses of the diagnosed effects.

The actuator's chain (``hil.effects``, ``hil.physics``) is ``u -> amplifier -> PI + creep ->
asymmetry -> dynamics, delay -> encoder (+ interpolation error)``; the feedforward inverts it from
the end, one part each, all from the model file's own ``[effects.NAME]`` parameters:

- ``dynamics`` and ``delay``: a stable inverse of their sampled linear part (``hil.compensation.linear``:
  ZPETC at the bilinear transform's zeros, a preview of the known reference for the delay);
- ``asymmetry``: the inverse of its static, monotone map (exact);
- ``creep``: Kuhnen's inverse creep operator: the creep the past voltage (or, for a creep of the
  position, the past position) causes now is known (the modes lag it by a sample), so the PI
  inverse is asked for the rest (exact);
- ``hysteresis``: Theorem 6, the exact PI inverse (``hil.hysteresis``), within the amplifier's range;
- ``amplifier``: a stable inverse of the amplifier's bandwidth (its sampled low-pass), then the
  command clipped to the range and the slew rate, counted in ``saturated``;
- ``encoder_error``: corrected on the measurement before the feedback (``correct_measurement``);
- ``drift`` and ``rate_dependence``: left to the feedback.

The feedforward reads the reference ``preview`` ticks ahead of the loop's own one tick
(``HilLoop(preview=ff.preview + 1)``): the linear inverses are non-causal. One tick is one call of a
compiled kernel (``scripts/bench_compensation.py --step`` measures it).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from hil.compensation.linear import LinearInverse, NotInvertible, delay_factor, stable_inverse
from hil.effects import EFFECTS
from hil.hysteresis import _inverse_kernel, check_inverse_model, check_thresholds
from hil.jit import njit
from hil.physics.amplifier import lowpass

__all__ = ["PARTS", "AugmentedFeedforward", "MeasurementCorrection", "NotInvertible"]

# the parts in the order of the chain's inverse; each can be switched off
PARTS = ("dynamics", "delay", "asymmetry", "creep", "hysteresis", "amplifier", "encoder_error")
LEFT_TO_FEEDBACK = ("drift", "rate_dependence")


@njit(cache=True, nogil=True)
def _fir_iir(x: float, num, den, xbuf, ybuf) -> float:  # pragma: no cover - compiled
    """One sample of ``num / den`` (``xbuf``, ``ybuf``: newest first, updated in place)."""
    for i in range(xbuf.size - 1, 0, -1):
        xbuf[i] = xbuf[i - 1]
    xbuf[0] = x
    acc = 0.0
    for i in range(num.size):
        acc += num[i] * xbuf[i]
    for i in range(1, den.size):
        acc -= den[i] * ybuf[i - 1]
    for i in range(ybuf.size - 1, 0, -1):
        ybuf[i] = ybuf[i - 1]
    if ybuf.size:
        ybuf[0] = acc
    return acc


@njit(cache=True, nogil=True)
def _rest(x: float, num, den, xbuf, ybuf) -> None:  # pragma: no cover - compiled
    """The filter at rest at input ``x``: every input and output sample as if held forever."""
    g = 0.0
    for i in range(num.size):
        g += num[i]
    d = 0.0
    for i in range(den.size):
        d += den[i]
    for i in range(xbuf.size):
        xbuf[i] = x
    for i in range(ybuf.size):
        ybuf[i] = x * g / d


@njit(cache=True, nogil=True)
def _step_kernel(
    x,
    mode,
    on,
    out_num,
    out_den,
    out_x,
    out_y,
    levels,
    slopes,
    bases,
    creep_b,
    creep_a,
    creep_s,
    r,
    w,
    pi_state,
    v_min,
    v_max,
    amp_num,
    amp_den,
    amp_x,
    amp_y,
    max_step,
    last,
    buf_in,
    buf_out,
    counts,
):  # pragma: no cover - compiled
    """One tick of the augmented feedforward; ``on`` = [started, out, asym, creep (2: driven by
    the position), amp]; ``last`` = [u_prev, creep's start]; ``counts`` = [saturated ticks, PI
    clipped, range, slew]. ``mode``: 2 a tick; 1 the chain without a command (priming); 0 the
    linear output inverse only; -1 only the start at rest at ``x``."""
    if on[0] == 0.0:  # at rest: the reference held at its first value, 0 V, no creep yet
        _rest(x, out_num, out_den, out_x, out_y)
        _rest(0.0, amp_num, amp_den, amp_x, amp_y)
        last[0] = 0.0
        last[1] = 0.0  # the node's creep builds from its first voltage: 0 V at start-up
        on[0] = 1.0
    if mode < 0:
        return 0.0
    # dynamics and delay: the position before them
    yw = _fir_iir(x, out_num, out_den, out_x, out_y) if on[1] != 0.0 else x
    if mode == 0:
        return 0.0
    # asymmetry: its static map inverted segment by segment (levels sorted)
    z = yw
    if on[2] != 0.0:
        for j in range(levels.size - 1, -1, -1):
            if yw > bases[j]:
                z = levels[j] + (yw - bases[j]) / slopes[j]
                break
    # creep: the part the past voltage causes now is known; the PI inverse makes the rest
    c = 0.0
    if on[3] != 0.0:
        for i in range(creep_s.size):
            c += creep_s[i]
    buf_in[0] = z - c
    clipped = _inverse_kernel(buf_in, r, w, pi_state, v_min, v_max, buf_out)
    v = buf_out[0]
    if on[3] != 0.0:
        if on[3] == 2.0:  # a creep driven by the position: the PI output the inverse reached
            h = 0.0
            for j in range(w.size):
                h += w[j] * pi_state[1 + j]
            du = h - last[1]
        else:
            du = v - last[1]
        for i in range(creep_s.size):
            creep_s[i] = creep_a[i] * creep_s[i] + creep_b[i] * du
    u = _fir_iir(v, amp_num, amp_den, amp_x, amp_y) if on[4] != 0.0 else v
    if mode == 1:
        counts[1] += clipped
        return 0.0
    hit = clipped
    if u > v_max:
        u = v_max
        counts[2] += 1
        hit = 1
    elif u < v_min:
        u = v_min
        counts[2] += 1
        hit = 1
    du = u - last[0]
    if du > max_step:
        u = last[0] + max_step
        counts[3] += 1
        hit = 1
    elif du < -max_step:
        u = last[0] - max_step
        counts[3] += 1
        hit = 1
    counts[1] += clipped
    if hit:
        counts[0] += 1
    last[0] = u
    return u


class MeasurementCorrection:
    """The encoder's interpolation error taken off the measurement: the position ``y`` with
    ``y + err(y) = y_m``, by two Newton steps from ``y_m`` (the error's slope is far below one)."""

    def __init__(self, effect: Any) -> None:
        self.effect = effect
        p = effect.params
        self.k = 2 * math.pi / p["period"]
        self.a1, self.p1, self.a2, self.p2 = p["amplitude"], p["phase"], p["amplitude2"], p["phase2"]

    def __call__(self, y_m: float) -> float:
        """The position [m] for the measured ``y_m`` [m]."""
        k, a1, p1, a2, p2 = self.k, self.a1, self.p1, self.a2, self.p2
        sin, cos = math.sin, math.cos
        y = y_m
        for _ in range(2):
            th = k * y
            f = y + a1 * sin(th + p1) + a2 * sin(2 * th + p2) - y_m
            y -= f / (1.0 + k * (a1 * cos(th + p1) + 2 * a2 * cos(2 * th + p2)))
        return y


class AugmentedFeedforward:
    """The feedforward of an augmented model (``[hysteresis]`` plus ``[effects.*]``) at period ``dt``.

    ``parts``: the parts to invert (default: every one the model has; see ``PARTS``); a part the
    model lacks is simply absent. ``series_order``: the truncation of the ZPETC series (higher is
    more exact at high frequencies and amplifies more near Nyquist). Raises ``NotInvertible``
    (a ``BadInput``, exit 2) naming the effect whose inverse would be unstable or does not exist.
    """

    def __init__(
        self,
        model: Any,
        dt: float,
        *,
        parts: tuple[str, ...] | list[str] | None = None,
        series_order: int = 4,
    ) -> None:
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt!r}")
        wanted = set(PARTS if parts is None else parts)
        unknown = wanted - set(PARTS)
        if unknown:
            raise ValueError(f"unknown feedforward part(s) {sorted(unknown)}; known: {', '.join(PARTS)}")
        self.dt = float(dt)
        self.model = model
        r, w = check_thresholds(model.thresholds, model.weights)
        check_inverse_model(r, w)
        self.r, self.w = r, w
        amp = model.amplifier
        self.v_min, self.v_max = float(amp.v_min), float(amp.v_max)
        effects = {name: EFFECTS[name].from_params(p) for name, p in model.effects.items()}
        self.effects = effects
        self.ran: dict[str, bool] = {}
        self.left_to_feedback = sorted(n for n in effects if n in LEFT_TO_FEEDBACK)

        # dynamics and delay
        out = LinearInverse.identity()
        if "dynamics" in effects and "dynamics" in wanted:
            b, a = effects["dynamics"].coeffs(dt)  # type: ignore[attr-defined]
            out = out.then(stable_inverse("dynamics", b, a, order=series_order))
        if "delay" in effects and "delay" in wanted:
            n, fir = delay_factor(float(effects["delay"].params["T"]), dt)
            out = out.then(stable_inverse("delay", fir, np.array([1.0]), delay=n, order=series_order))
        self.out_inverse = out
        for name in ("dynamics", "delay"):
            self.ran[name] = name in effects and name in wanted

        # asymmetry: y + sum g max(y - d, 0), levels sorted; bases are the map's values there
        levels, slopes, bases = np.empty(0), np.empty(0), np.empty(0)
        if "asymmetry" in effects and "asymmetry" in wanted:
            p = effects["asymmetry"].params
            order = np.argsort(p["levels"])
            lv = np.asarray(p["levels"], float)[order]
            g = np.asarray(p["gains"], float)[order]
            slopes = 1.0 + np.cumsum(g)
            if np.any(slopes <= 0):
                j = int(np.argmax(slopes <= 0))
                raise NotInvertible(
                    f"[effects.asymmetry]: the map's slope above level {lv[j]:g} m is {slopes[j]:g} "
                    "(1 + the gains engaged must stay positive): it is not monotone, it has no inverse"
                )
            levels = lv
            bases = np.array([lv[j] + float(np.sum(g[:j] * (lv[j] - lv[:j]))) for j in range(lv.size)])
        self.ran["asymmetry"] = "asymmetry" in effects and "asymmetry" in wanted

        # creep: its modes at this period (the effect's own discretisation)
        cb, ca = np.empty(0), np.empty(0)
        by_position = False
        if "creep" in effects:
            coeffs = effects["creep"]._coeffs(dt)  # type: ignore[attr-defined]
            cb = np.array([c[0] for c in coeffs])
            ca = np.array([c[1] for c in coeffs])
            by_position = bool(effects["creep"].params["by_position"])
            if "creep" in wanted:  # a creep of the position: gains [-], against a slope of 1
                _check_creep(cb, ca, np.ones(1) if by_position else w)
        self.ran["creep"] = "creep" in effects and "creep" in wanted
        self.ran["hysteresis"] = True  # the core: always (switch it off with a NoFeedforward)

        # the amplifier's bandwidth
        ampi = LinearInverse.identity()
        ba = lowpass(amp.bandwidth, amp.damping, dt)
        if ba is not None and "amplifier" in wanted:
            ampi = stable_inverse("amplifier", ba[0], ba[1], order=series_order)
        self.amp_inverse = ampi
        self.ran["amplifier"] = ba is not None and "amplifier" in wanted
        self.max_step = amp.slew_rate * dt if math.isfinite(amp.slew_rate) else math.inf

        enc = effects.get("encoder_error")
        self.ran["encoder_error"] = enc is not None and "encoder_error" in wanted
        self.correct_measurement = MeasurementCorrection(enc) if self.ran["encoder_error"] else None

        self.preview = out.preview + ampi.preview
        self._levels, self._slopes, self._bases = levels, slopes, bases
        self._cb, self._ca = cb, ca
        self._on = np.array(
            [0.0, float(bool(out.parts)), float(self.ran["asymmetry"] and levels.size > 0)]
            + [(2.0 if by_position else 1.0) * float(self.ran["creep"]), float(self.ran["amplifier"])]
        )
        self.reset()

    def reset(self) -> None:
        """Back to the start: at rest, 0 V, the PI's virgin state."""
        o, a = self.out_inverse, self.amp_inverse
        self._on[0] = 0.0
        self._out_x, self._out_y = np.zeros(o.num.size), np.zeros(max(o.den.size - 1, 0))
        self._amp_x, self._amp_y = np.zeros(a.num.size), np.zeros(max(a.den.size - 1, 0))
        self._creep_s = np.zeros(self._cb.size)
        self._pi = np.zeros(1 + self.r.size)
        self._last = np.zeros(2)
        self._buf_in, self._buf_out = np.empty(1), np.empty(1)
        self._counts = np.zeros(4, dtype=np.int64)

    @property
    def saturated(self) -> int:
        """Ticks whose command hit the amplifier's range or slew rate (the PI inverse's own clips too)."""
        return int(self._counts[0])

    @property
    def saturation(self) -> dict[str, int]:
        """The saturated ticks by cause: ``pi_range`` (the PI inverse), ``range``, ``slew``."""
        c = self._counts
        return {"ticks": int(c[0]), "pi_range": int(c[1]), "range": int(c[2]), "slew": int(c[3])}

    def step(self, y_d: float) -> float:
        """``u_ff`` [V] for the reference ``preview`` ticks ahead of the target, ``y_d`` [m]."""
        if y_d != y_d or y_d in (math.inf, -math.inf):
            raise ValueError(f"non-finite desired output {y_d!r}")
        return self._kernel(y_d, 2)

    def prime(self, y_ref: ArrayLike) -> None:
        """Before the first tick: the reference's first ``preview + 1`` samples ``y_ref[0..P]`` [m]
        (the actuator at rest at ``y_ref[0]`` before, as it is at 0 V), so that the first tick's
        command already makes the reference's second sample: the non-causal inverses are filled
        with the reference's start instead of a jump at the preview's end."""
        yr = np.asarray(y_ref, float).ravel()
        if yr.size == 0 or not np.all(np.isfinite(yr)):
            raise ValueError("prime needs finite reference samples")
        self.reset()
        self._kernel(float(yr[0]), -1)
        po = self.out_inverse.preview
        for i in range(1, self.preview + 1):
            self._kernel(float(yr[min(i, yr.size - 1)]), 1 if i - po >= 1 else 0)

    def _kernel(self, y_d: float, mode: int) -> float:
        o, a = self.out_inverse, self.amp_inverse
        return float(
            _step_kernel(
                y_d,
                mode,
                self._on,
                o.num,
                o.den,
                self._out_x,
                self._out_y,
                self._levels,
                self._slopes,
                self._bases,
                self._cb,
                self._ca,
                self._creep_s,
                self.r,
                self.w,
                self._pi,
                self.v_min,
                self.v_max,
                a.num,
                a.den,
                self._amp_x,
                self._amp_y,
                self.max_step,
                self._last,
                self._buf_in,
                self._buf_out,
                self._counts,
            )
        )

    def run(self, y_d: ArrayLike) -> np.ndarray:
        """The commands for a whole reference ``y_d`` [m] (held at its end for the preview), so
        that the model's actuator driven by them follows ``y_d`` sample for sample; from reset."""
        yd = np.asarray(y_d, float).ravel()
        if yd.size == 0:
            return np.empty(0)
        p = self.preview
        # as the loop runs it: tick k's command makes sample k + 1 of a reference that starts at rest
        ref = np.concatenate([yd[:1], yd, np.full(p, yd[-1])])
        self.prime(ref[: p + 1])
        return np.array([self.step(float(ref[k + 1 + p])) for k in range(yd.size)])

    def describe(self) -> dict[str, Any]:
        """What the recording's sidecar says: which parts ran, which the feedback is left with."""
        return {
            "kind": "augmented",
            "thresholds": self.r.tolist(),
            "weights": self.w.tolist(),
            "parts": {k: bool(v) for k, v in self.ran.items()},
            "ran": [k for k in PARTS if self.ran.get(k)],
            "effects": sorted(self.effects),
            "left_to_feedback": self.left_to_feedback,
            "preview_ticks": self.preview,
            "dynamics_inverse_gain_max": self.out_inverse.gain(),
            "amplifier_inverse_gain_max": self.amp_inverse.gain(),
        }

    def __repr__(self) -> str:
        ran = ", ".join(k for k in PARTS if self.ran.get(k))
        return f"<AugmentedFeedforward {ran} preview={self.preview} dt={self.dt:g}>"


def _check_creep(b: np.ndarray, a: np.ndarray, w: np.ndarray) -> None:
    """Refuse creep whose inverse operator is unstable: the recursion ``u = (z - sum s) / slope``,
    ``s_i <- a_i s_i + b_i u`` must be stable for every branch slope of the PI model (from ``w_1``
    after a reversal to ``sum w`` on the outer branch)."""
    partial = np.cumsum(w)
    for slope in np.unique(np.concatenate([partial, [partial[0], partial[-1]]])):
        # poles of 1 / (1 + C(z) / slope), C(z) = sum b_i z^-1 / (1 - a_i z^-1)
        den = np.array([1.0])
        for ai in a:
            den = np.convolve(den, [1.0, -ai])
        num = np.zeros(den.size)
        for i, bi in enumerate(b):
            others = np.array([1.0])
            for j, aj in enumerate(a):
                if j != i:
                    others = np.convolve(others, [1.0, -aj])
            num[1 : 1 + others.size] += bi / slope * others
        poles = np.roots(den + num)
        if poles.size and np.max(np.abs(poles)) >= 1.0:
            raise NotInvertible(
                f"[effects.creep]: gains {b.tolist()} (per sample) against a branch slope of {slope:g} m/V "
                f"give the inverse creep operator a pole at |z| = {np.max(np.abs(poles)):.3f} >= 1: "
                "its inverse would be unstable"
            )


def parts_arg(text: str) -> tuple[str, ...]:
    """``--ff-off``'s value: a comma list of the augmented feedforward's parts (``PARTS``)."""
    import argparse

    names = tuple(p.strip() for p in text.split(",") if p.strip())
    bad = [p for p in names if p not in PARTS or p == "hysteresis"]
    if not names or bad:
        known = ", ".join(p for p in PARTS if p != "hysteresis")
        raise argparse.ArgumentTypeError(f"unknown part(s) {', '.join(bad) or repr(text)}; known: {known}")
    return names

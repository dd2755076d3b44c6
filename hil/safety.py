"""Watchdogs of the loop for what the node cannot see: an unstable loop and a loop that is not tracking.

- Saturation: the command swinging from one amplifier limit to the other, again and again, within a
  few ticks each time, is a limit cycle at the rails: the feedback is unstable (e.g. a far too high
  ``beta``). A command at the limits in more than ``rail_share`` of the ticks of any ``rail_window``
  (a slower limit cycle, or one limit held) on a reference the model's inverse reaches (the run
  checks it before tick 0) is a loop out of control: a delay, a slew rate or a resonance the
  feedback cannot follow. A reference beyond the actuator's reach, run on purpose
  (``--allow-saturation``: ``rail_share`` off), saturates at one limit and is not stopped.
- Encoder scale: the position's response to the first commands against the model's prediction for
  them (``ScaleCheck``): a response that is the prediction times a factor far from 1 is a host
  encoder scale (``[encoder]``) other than the node's, e.g. 4 um / 16384 read as 0.5 um / 4096;
  the loop would drive the actuator to twice (or half) every reference and on to the rail.
- Bounded error: the tracking error can never exceed ``|y_ref| + the stroke`` while the encoder and
  the loop work; beyond ``margin`` times that, the loop stops. When the command has just been
  swinging between the limits, more slowly than a limit cycle at the rails, the error grew in an
  oscillation: the loop is unstable (a lightly damped resonance the feedback excites rings past the
  static stroke), and it is said so, not blamed on the encoder.

Both are called from the tick only when something is already unusual (a clipped command, a large
error), so a normal tick pays two float comparisons.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable

import numpy as np

from hil.errors import EncoderScale, ErrorBound, Saturated, Unstable


def stroke(thresholds, weights, v_min: float, v_max: float) -> float:
    """Largest ``|y|`` [m] the PI model reaches from rest over ``[v_min, v_max]`` [V]."""
    r, w = np.asarray(thresholds, float), np.asarray(weights, float)
    up = float(np.sum(w * np.clip(v_max - r, 0.0, None)))
    down = float(np.sum(w * np.clip(-v_min - r, 0.0, None)))
    return max(abs(up), abs(down))


# a command at the limits in more than this share of the ticks of any window of RAIL_WINDOW [s]
# (at least 10 ticks) stops the loop (``Saturated``): a limit held, or a limit cycle slower than
# ``Unstable``'s; a transient clip of a few ticks (a step) is far below it
RAIL_SHARE = 0.25
RAIL_WINDOW = 0.1
# a clip where the feedforward is within this share of the range of the limit is the reference's
# own (at rest at a unipolar amplifier's 0 V, a dwell at the stroke's end): not counted
RAIL_ASKED = 0.01
# before tick 0 a reference is refused at this share of a window lagged by the slew rate: below the
# stop's, as the closed loop's clipping runs a little past the amplifier's own lag
SLEW_SHARE = 0.2


def asked_limits(v_min: float, v_max: float) -> tuple[float, float]:
    """The feedforward voltages [V] at or beyond which a clip at ``v_min`` or ``v_max`` is the
    reference's own (``RAIL_ASKED`` of the range from each limit): the low one, the high one."""
    band = RAIL_ASKED * (v_max - v_min)
    return v_min + band, v_max - band


def window_ticks(dt: float, window: float = RAIL_WINDOW) -> int:
    """The ticks of ``dt`` [s] in a ``window`` [s] of the rail rules, at least 10."""
    return max(10, int(math.ceil(window / dt)))


def in_window(flags: np.ndarray, w: int) -> np.ndarray:
    """Per tick, how many of the last ``w`` ticks (itself included) are flagged."""
    return np.convolve(flags, np.ones(w, int), "full")[: flags.size]


class Watchdog:
    """Rail-to-rail swings and the error bound, at the loop's period ``dt`` [s].

    ``swings``: rail-to-rail swings in a row, each within ``within`` ticks of the last, that make
    the loop unstable; ``error_bound`` [m] (``inf``: off); ``oscillation`` [s]: an error beyond the
    bound after at least two swings, each within this of the last and the last this recent, is an
    oscillation (down to 10 Hz at the default 0.05 s).
    """

    def __init__(
        self,
        dt: float,
        error_bound: float = np.inf,
        swings: int = 20,
        within: int = 5,
        oscillation: float = 0.05,
        rail_share: float | None = RAIL_SHARE,
        rail_window: float = RAIL_WINDOW,
        where: str = "",
    ):
        self.dt = float(dt)
        self.where = where  # the start of every message (a stage's "axis x: ")
        self.rail_share = rail_share
        self.rail_window = window_ticks(self.dt, rail_window)
        self._clips: collections.deque[int] = collections.deque()  # clipped ticks in the window
        self.error_bound = float(error_bound)
        self.swings, self.within = int(swings), int(within)
        self.slow = max(int(math.ceil(oscillation / self.dt)), self.within)
        self._side = 0
        self._k_last = -(10**9)
        self._k_swing = -(10**9)  # tick of the last change of side
        self._count = 0
        # clips in a row on alternating sides, each within ``slow`` ticks of the last (the first of a
        # series counts one: two swings are three)
        self._turns = 0

    def clipped(self, k: int, side: int, asked: bool = False) -> None:
        """Tick ``k`` clipped the command at the upper (``side`` = 1) or lower (-1) limit;
        ``asked``: the feedforward itself was at that limit (within ``RAIL_ASKED`` of the range:
        a unipolar amplifier at rest at 0 V, a reference at the stroke's end), so the clip is the
        feedback's noise on a limit the reference asks for, not a loop out of control."""
        if self.rail_share is not None and not asked:
            clips, w = self._clips, self.rail_window
            clips.append(k)
            while clips[0] <= k - w:
                clips.popleft()
            fast = self._count > 0 and k - self._k_swing <= self.within  # Unstable's limit cycle
            if len(clips) > self.rail_share * w and not fast:
                raise Saturated(
                    f"{self.where}the command was at the amplifier's limits in {len(clips)} of the {w} "
                    f"ticks up to t={k * self.dt:.4f} s, on a reference the model's inverse reaches: "
                    "the loop is not in control (a rig weaker than its model, a delay, a slew rate or "
                    "a resonance the feedback cannot follow, or its gains too high); hil run "
                    "--allow-saturation runs on"
                )
        if k - self._k_last > self.within:
            self._count = 0  # a pause: the swings so far were not a limit cycle
        if side != self._side:
            self._turns = self._turns + 1 if k - self._k_swing <= self.slow else 1
            if k - self._k_last <= self.within:
                if k - self._k_swing > self.within:
                    self._count = 0  # clipped at one limit since the last swing: not a limit cycle
                self._count += 1
            self._k_swing = k
            if self._count >= self.swings:
                raise Unstable(
                    f"{self.where}the command swung between the amplifier's limits {self._count} times "
                    f"in a row, every {self.within} ticks or faster, up to t={k * self.dt:.4f} s: the "
                    "loop is unstable (controller gain too high?)"
                )
        self._side = side
        self._k_last = k

    def error(self, k: int, e: float) -> None:
        """Tick ``k`` has ``|e|`` above the bound."""
        if self._turns >= 3 and k - self._k_last <= self.slow:
            raise Unstable(
                f"{self.where}tracking error {e:.3g} m at t={k * self.dt:.4f} s exceeds the bound "
                f"{self.error_bound:.3g} m (reference plus the actuator's whole stroke) while the command "
                f"swings between the amplifier's limits ({self._turns - 1} swings, each within "
                f"{self.slow * self.dt * 1e3:g} ms): "
                "the loop is unstable, an oscillation growing past the stroke (a lightly damped "
                "resonance the feedback excites? lower beta or kp)"
            )
        raise ErrorBound(
            f"{self.where}tracking error {e:.3g} m at t={k * self.dt:.4f} s exceeds the bound "
            f"{self.error_bound:.3g} m (reference plus the actuator's whole stroke): the encoder or the "
            "loop is not working"
        )


SCALE_BAND = (0.6, 1 / 0.6)  # measured / predicted response a model may be off by and still be run
SCALE_FIT = 0.95  # the least correlation of response and prediction that makes the factor a scale
SCALE_SHARE = 0.05  # the prediction must have moved this share of the stroke (and SCALE_COUNTS)
SCALE_COUNTS = 100
SCALE_FRESH = 0.9  # the least share of fresh answers in a window the scale is judged on


class ScaleCheck:
    """The encoder scale, from the response to the first commands (``EncoderScale`` if wrong).

    At ticks ``first, 2 first, 4 first, ...`` up to ``last`` the loop hands the commands and the
    positions so far (``at``); once the model's prediction for those commands (the PI model from
    rest, y[k] answering u[k-1]) or the position has moved ``SCALE_SHARE`` of the stroke and
    ``SCALE_COUNTS`` counts, the displacement measured is fitted as the prediction times a factor:
    a good fit (correlation >= ``SCALE_FIT``) with a factor outside ``SCALE_BAND``, at two checks in
    a row (the second at twice the ticks, unless the first was the last), cannot be a model's error
    of fit or a glitch; it is a scale. A window whose answers are fresh for less than
    ``SCALE_FRESH`` of its ticks is not judged (a stale answer holds an old position): the next one
    is. A response that is no scaled copy of the prediction (a resonance, noise) is not judged here.
    The loop pays a store and a comparison a tick, and one simulation a check.
    """

    def __init__(
        self,
        thresholds,
        weights,
        resolution: float,
        reach: float,
        dt: float,
        first: int = 16,
        last: int = 1024,
        predict: Callable[[np.ndarray], np.ndarray] | None = None,
    ):
        from hil.hysteresis import PrandtlIshlinskii

        self.pi = PrandtlIshlinskii(thresholds, weights)
        # the positions [m] for commands [V] from rest: the PI alone, or the model's whole chain
        self.predict = self.pi.simulate if predict is None else predict
        self.res, self.dt = float(resolution), float(dt)
        self.need = max(SCALE_SHARE * float(reach), SCALE_COUNTS * self.res)
        self.first, self.last = int(first), int(last)
        self.factor: float | None = None  # measured / predicted, once judged
        self.suspect: float | None = None  # a factor out of the band, to be seen again

    @classmethod
    def for_model(cls, model, dt: float, last: int = 1024, **kw) -> ScaleCheck:
        """The check of ``model``'s encoder scale at period ``dt`` [s]: its prediction is the
        model's own chain (amplifier, PI, ``[effects.*]``: ``hil.physics``) where the model has
        more than the PI, so a creep, a resonance or an amplifier's lag is not taken for a scale."""
        a = model.amplifier
        plain = not model.effects and not a.bandwidth and a.slew_rate == float("inf")
        predict = None
        if not plain:  # the chain's parts built once: a check runs inside a tick of the loop
            from hil.physics import Actuator, AmplifierModel

            amp, act = AmplifierModel(a, dt), Actuator(model)
            t = np.arange(last + 2) * dt

            def predict(u: np.ndarray) -> np.ndarray:
                return act.simulate(t[: u.size], amp.apply(u))

        reach = stroke(model.thresholds, model.weights, a.v_min, a.v_max)
        return cls(
            model.thresholds,
            model.weights,
            model.encoder.resolution,
            reach,
            dt,
            last=last,
            predict=predict,
            **kw,
        )

    def at(
        self, k: int, u: np.ndarray, y: np.ndarray, fresh: np.ndarray, executed: np.ndarray | None = None
    ) -> int:
        """Judge ticks ``0..k`` (commands ``u``, positions ``y`` [m], ``fresh`` answers, the ticks
        ``executed``: a missed one held the command before it); return the next tick to be called
        at (one past any tick: done)."""
        done = 1 << 62
        nxt = 2 * k if 2 * k <= self.last else done
        if k < 2 or not fresh[0]:
            return done if not fresh[0] else nxt
        u = u[:k]
        if executed is not None and not executed[:k].all():  # real time: a missed tick held
            idx = np.maximum.accumulate(np.where(executed[:k], np.arange(k), 0))
            u = u[idx]
        pred = self.predict(np.r_[0.0, u])[1:]  # y[j + 1] answers u[j], from rest at 0 V
        ok = fresh[1 : k + 1]
        sent = k if executed is None else int(executed[:k].sum())  # a missed tick asks no answer
        if ok.sum() < SCALE_FRESH * sent:  # a link that answers late: a held position is no response
            return nxt
        dm, dy = pred[ok], y[1 : k + 1][ok] - y[0]
        if dm.size < 2 or max(np.max(np.abs(dm)), np.max(np.abs(dy))) < self.need:
            return nxt
        mm, yy, my = float(dm @ dm), float(dy @ dy), float(dm @ dy)
        if mm <= 0.0:  # the model predicts no motion yet (its delay): no factor to judge, later
            return nxt
        factor = my / mm
        fit = my / np.sqrt(mm * yy) if yy > 0 else 1.0  # not moving at all: a factor 0, exactly
        self.factor = factor
        if abs(fit) >= SCALE_FIT and not SCALE_BAND[0] <= factor <= SCALE_BAND[1]:
            if self.suspect is None and nxt != done:
                # a wrong scale lasts: judged again at twice the ticks before the run is stopped,
                # so one glitch of a loaded machine (a burst of late answers) is not called a scale
                self.suspect = factor
                return nxt
            peak = int(np.argmax(np.abs(dm)))
            raise EncoderScale(
                f"the position moved {factor:.3g} times what the model predicts for the first {k} "
                f"commands ({dy[peak] * 1e6:.3g} um for {dm[peak] * 1e6:.3g} um at t={k * self.dt:.4g} "
                f"s): the host's encoder scale ([encoder] signal_period / interpolation, "
                f"{self.res * 1e12:.4g} pm a count) is not the node's, or the weights are off that much"
            )
        return done


def reach_problem(model, reference, dt: float) -> str | None:
    """Why the reference ``y_ref`` [m] per tick of ``dt`` [s] cannot be tracked within the model's
    input range (``Model.voltage_range``), or ``None``: the voltage the model's inverse needs for it,
    from rest, is the feedforward's and, in steady state, what feedback alone would have to command.
    Known before tick 0, so a reference in the wrong unit (um for m) is refused before it is driven."""
    from hil.hysteresis import InverseFeedforward, PrandtlIshlinskii

    lo, hi = model.voltage_range()
    ref = np.asarray(reference, float)
    if not ref.size:
        return None
    where = (
        "the amplifier's range"
        if (lo, hi) == (model.amplifier.v_min, model.amplifier.v_max)
        else "the data's span, [hysteresis] identified_span"
    )
    try:
        u = InverseFeedforward(model.thresholds, model.weights).run(ref)
    except ValueError:  # a model without an inverse (run without feedforward): its reach from rest
        pi = PrandtlIshlinskii(model.thresholds, model.weights)
        y_lo, y_hi = (float(pi.simulate(np.array([0.0, v]))[-1]) for v in (lo, hi))
        out = np.flatnonzero((ref < min(y_lo, 0.0)) | (ref > max(y_hi, 0.0)))
        if not out.size:
            return None
        k = int(out[0])
        return (
            f"y_ref {ref[k]:.4g} m at t={k * dt:.4g} s is beyond the model's reach from rest "
            f"[{y_lo:.4g}, {y_hi:.4g}] m over [{lo:g}, {hi:g}] V ({where})"
        )
    tol = 1e-9 * (hi - lo)
    out = np.flatnonzero((u < lo - tol) | (u > hi + tol))
    if not out.size:
        return _slew_problem(model, ref, u, dt)
    k = int(out[0])
    kp = int(np.argmax(u)) if u[k] > hi else int(np.argmin(u))  # the worst, on the side first left
    return (
        f"y_ref {ref[kp]:.4g} m at t={kp * dt:.4g} s needs {u[kp]:.4g} V (the model's inverse), "
        f"outside [{lo:g}, {hi:g}] V ({where}) in {out.size} of {ref.size} ticks from t={k * dt:.4g} s"
    )


def _slew_problem(model, ref: np.ndarray, u: np.ndarray, dt: float) -> str | None:
    """Why the inverse's voltage ``u`` [V] for ``ref`` [m] outruns the amplifier's slew rate, from
    rest at 0 V, or ``None``: where the amplifier, limited to ``slew_rate``, would still be behind
    the command in more than ``SLEW_SHARE`` of the ticks of a ``RAIL_WINDOW`` (below the share at
    which the run stops as ``Saturated``), the error grows and the feedback drives the rail. A step's
    short slew is not refused; a reference too fast throughout is."""
    slew = model.amplifier.slew_rate
    if not math.isfinite(slew) or not u.size:
        return None
    step = slew * dt * (1 + 1e-9)
    behind = np.zeros(u.size, bool)
    prev = 0.0  # the amplifier's output, slewing after the command
    for k, v in enumerate(u.tolist()):
        d = v - prev
        if d > step:
            prev, behind[k] = prev + step, True
        elif d < -step:
            prev, behind[k] = prev - step, True
        else:
            prev = v
    w = window_ticks(dt)
    count = in_window(behind, w)
    if count.max() <= SLEW_SHARE * w:
        return None
    k = int(np.argmax(count > SLEW_SHARE * w))
    rate = float(np.max(np.abs(np.diff(u, prepend=0.0)))) / dt
    return (
        f"y_ref needs the voltage to change at up to {rate:.4g} V/s (the model's inverse): the "
        f"amplifier's slew_rate {slew:g} V/s would lag it in {int(count[k])} of the {w} ticks up to "
        f"t={k * dt:.4g} s ({int(behind.sum())} of {ref.size} in all): the feedback would be driven "
        "to the limits"
    )


def feedforward_problem(ff, reference, dt: float) -> str | None:
    """Why the feedforward ``ff`` cannot make the reference ``y_ref`` [m] per tick of ``dt`` [s]
    within the amplifier's range and slew rate, or ``None``: an augmented feedforward
    (``hil.compensation``) run once offline on the whole reference (it is a function of the
    reference alone), a command it had to clip means the run would drive the rail. The PI inverse
    alone is ``reach_problem``'s."""
    from hil.compensation import AugmentedFeedforward

    if not isinstance(ff, AugmentedFeedforward):
        return None
    ref = np.asarray(reference, float)
    if not ref.size:
        return None
    u = ff.run(ref)
    sat = ff.saturation
    if not sat["ticks"]:
        return None
    if not sat["range"] and not sat["pi_range"] and math.isfinite(ff.max_step):
        # at the slew rate only: refused as the PI inverse's reference is, when the amplifier would
        # lag in more than ``SLEW_SHARE`` of a window (a step's few ticks of slew run)
        slewing = np.abs(np.diff(u, prepend=0.0)) >= ff.max_step * (1 - 1e-9)
        w = window_ticks(dt)
        if in_window(slewing, w).max() <= SLEW_SHARE * w:
            return None
    lo, hi = ff.v_min, ff.v_max
    tol = 1e-9 * (hi - lo)
    at = np.flatnonzero((u <= lo + tol) | (u >= hi - tol))
    first = f" from t={int(at[0]) * dt:.4g} s" if at.size else ""
    d = ff.describe()
    causes = {
        "the range": sat["range"],
        "the slew rate": sat["slew"],
        "the PI inverse's range": sat["pi_range"],
    }
    cause = max(causes, key=lambda k: causes[k])
    gain = (
        f" (dynamics inverse gain up to {d['dynamics_inverse_gain_max']:.3g})"
        if {"dynamics", "bandwidth"} & set(d["ran"])
        else ""
    )
    return (
        f"its augmented feedforward ({', '.join(d['ran'])}) would clip {sat['ticks']} of {ref.size} "
        f"commands{first}, most at {cause}{gain}"
    )


def rail_share(model, reference, dt: float, share: float | None = RAIL_SHARE) -> float | None:
    """The watchdog's ``rail_share`` for a run of ``reference`` [m] per tick of ``dt`` [s]:
    ``share``, or ``None`` (off) when the reference is beyond the model's reach (``reach_problem``:
    its range or slew rate), where the command saturating is what was asked for."""
    if share is None or reach_problem(model, reference, dt) is not None:
        return None
    return share


def error_bound(model, reference, margin: float = 3.0) -> float:
    """``margin`` times (the largest ``|y_ref|`` plus the model's stroke) [m]."""
    a = model.amplifier
    ref = np.asarray(reference, float)
    peak = float(np.max(np.abs(ref))) if ref.size else 0.0
    return margin * (peak + stroke(model.thresholds, model.weights, a.v_min, a.v_max))

"""Direct closed-loop tuning of the feedforward (the paper's C3), run through the loop over CAN.

- Procedure 1 (linear spring, ``F = c``): step ``c`` up from 0, read the asymptotic error at the
  end of each constant segment (eq. (4)), stop when it grows again, keep the best ``c``.
- Procedure 2 (hysteresis): thresholds equidistant over ``[0, v_max)`` or given; each weight starts
  high and is stepped down; weight ``j`` is judged at the end of the staircase level where operators
  ``1..j`` are dragged and ``j+1..N`` are not; weights are tuned in order ``j = 1..N``; optionally
  ``N`` grows when the result is not good enough (step 6).
- Beyond the paper, ``mode="auto"``: the asymptotic error is linear in the tuned parameter (eq. (4)
  and Remark 7), so a secant search on its sign and size replaces the fixed steps.

The levels of the Procedure 2 staircase are chosen in *input* terms: level ``k`` is the output that
the current feedforward assigns to the input ``a_k`` half-way between ``r_k`` and ``r_{k+1}``, so the
feedforward input sits in the band of exactly ``k`` active operators whatever the weights under test.

The tuner only talks to the bus: on the in-process virtual bus the simulated actuator comes from
``sim_model``, which the tuner passes to the node and never reads.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from hil import plots
from hil.control import HysteresisFeedforward, SpringFeedforward
from hil.errors import TuningError
from hil.hysteresis import check_inverse_model, check_thresholds
from hil.model import Controller, Model
from hil.searches import manual_search, secant_search
from hil.trajectories import piecewise_constant, settle_time, staircase
from hil.tuning_runner import Runner, TuningStep
from hil.validate import MAX_TICKS

LOG = logging.getLogger(__name__)

__all__ = [
    "Runner",
    "TuningStep",
    "TuningResult",
    "TuningError",
    "tune_spring",
    "tune_hysteresis",
    "validate",
    "asymptotic_errors",
    "tuning_controller",
    "equidistant_thresholds",
    "spring_defaults",
]


@dataclass
class TuningResult:
    """What a tuning run found: ``c`` (Procedure 1) or ``thresholds`` and ``weights``
    (Procedure 2), every step, and the files written."""

    kind: str
    mode: str
    experiments: int
    steps: list[TuningStep] = field(default_factory=list)
    c: float | None = None
    thresholds: list[float] | None = None
    weights: list[float] | None = None
    model_file: str | None = None
    plot: str | None = None
    # the starting model's [effects.*], left out of the tuned model (``_finish``)
    dropped_effects: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        """The result as ``tuning.json`` and ``hil tune --json`` give it."""
        out = {"kind": self.kind, "mode": self.mode, "experiments": self.experiments}
        if self.c is not None:
            out["c"] = self.c
        if self.weights is not None:
            out["weights"] = self.weights
            out["thresholds"] = self.thresholds
        out["model_file"] = self.model_file
        out["plot"] = self.plot
        if self.dropped_effects:
            out["dropped_effects"] = self.dropped_effects
        return out


def asymptotic_errors(e: np.ndarray, dt: float, segments, tail: float = 0.25) -> np.ndarray:
    """Mean error over the last ``tail`` fraction of each constant segment ``(t_start, t_end)``;
    ``e`` is indexed by tick."""
    out = []
    for t0, t1 in segments:
        k1 = min(int(round(t1 / dt)), e.size)
        k0 = max(int(round((t1 - tail * (t1 - t0)) / dt)), 0)
        tail_e = e[k0:k1]
        tail_e = tail_e[np.isfinite(tail_e)]  # missed ticks (real time) carry NaN
        if tail_e.size < 1:
            raise TuningError(f"segment [{t0:.3f}, {t1:.3f}] s has no samples at dt = {dt} s")
        out.append(float(np.mean(tail_e)))
    return np.array(out)


def tuning_controller(model: Model, stiffness: float, gamma: float = 0.3) -> Controller:
    """A softer feedback for tuning experiments so that eq. (4)'s ``gamma = alpha/(alpha + beta k)``
    is about ``gamma``: the asymptotic error is then large enough to read at the encoder."""
    ctl = model.controller
    if ctl.kind != "lowpass" or ctl.alpha <= 0:
        return ctl
    beta = ctl.alpha * (1.0 / gamma - 1.0) / stiffness
    return replace(ctl, beta=min(ctl.beta, beta))


# --------------------------------------------------------------------------- Procedure 1


def spring_defaults(model: Model) -> tuple[float, float]:
    """Procedure 1's default ``(step, amplitude)``: a step of 2 % of the model's ``1/k`` [V/m]
    and steps of 30 % of the stroke at ``v_max`` [m], with ``k`` the sum of the model's weights."""
    k = float(np.sum(model.weights))
    return 0.02 / k, 0.3 * k * model.amplifier.v_max


def tune_spring(
    runner: Runner,
    *,
    step: float | None = None,
    amplitude: float | None = None,
    mode: str = "manual",
    c0: float = 0.0,
    hold: float | None = None,
    stiffness_guess: float | None = None,
    max_experiments: int = 400,
) -> TuningResult:
    """Procedure 1: tune ``c`` of ``F = c`` [V/m] on a spring, by fixed ``step`` [V/m] or the
    secant, on steps of ``amplitude`` [m] (defaults: ``spring_defaults(runner.model)``)."""
    model = runner.model
    d_step, d_amp = spring_defaults(model)
    step = d_step if step is None else step
    amplitude = d_amp if amplitude is None else amplitude
    k_guess = stiffness_guess or float(np.sum(model.weights))
    ctl = tuning_controller(model, k_guess)
    min_hold = settle_time(ctl.alpha, ctl.beta, k_guess)
    hold = hold or min_hold
    _check_hold(hold, min_hold, model.controller.rate)
    counts = amplitude / model.encoder.resolution
    if counts < 10:  # a step the encoder hardly sees: every experiment's error is its quantisation
        raise ValueError(
            f"spring tuning amplitude {amplitude:.3g} m is {counts:.3g} encoder counts "
            f"({model.encoder.resolution:.3g} m each): at least 10 are needed to see the step"
        )
    # the steps go both ways from 0 V: a unipolar amplifier cannot make the negative one (it sat at
    # 0 V for 40 % of the experiment and the spring converged 4x off)
    for sign in (1.0, -1.0):
        _check_reach(model, sign * amplitude / k_guess, "spring tuning amplitude (steps both ways from 0 V)")
    traj = piecewise_constant([0.0, amplitude, 0.0, -amplitude, 0.0], hold, name="procedure1")
    segs = [traj.segments[1], traj.segments[3]]
    levels = np.array([amplitude, -amplitude])

    def evaluate(c: float) -> float:
        dt, e, rec = runner(traj, SpringFeedforward(c), ctl, "c", c)
        errs = asymptotic_errors(e, dt, segs) / levels  # eq. (4): gamma (1 - k c)
        score = float(np.mean(errs))
        runner.record(TuningStep(len(runner.steps) + 1, "c", c, errs.tolist(), score, rec), e)
        return score

    if mode == "manual":
        c = manual_search(evaluate, c0, step, -math.inf, max_experiments)
    elif mode == "auto":
        tol = 0.5 * model.encoder.resolution / abs(amplitude)
        c = secant_search(evaluate, c0, c0 + step, tol, -math.inf, math.inf)
    else:
        raise ValueError(f"mode must be 'manual' or 'auto', got {mode!r}")
    tuned = replace(model, thresholds=[0.0], weights=[1.0 / c] if c > 0 else model.weights)
    res = TuningResult("spring", mode, len(runner.steps), list(runner.steps), c=c)
    return _finish(runner, res, tuned if c > 0 else None, "Procedure 1: asymptotic error per value of c")


# --------------------------------------------------------------------------- Procedure 2


def equidistant_thresholds(n: int, v_max: float) -> list[float]:
    """``r_j = (j - 1) v_max / N``: equidistant over ``[0, v_max)`` (Sec. VI.B)."""
    if n < 1:
        raise ValueError("need at least one play operator")
    return [v_max * j / n for j in range(n)]


def tune_hysteresis(
    runner: Runner,
    *,
    thresholds=None,
    n_operators: int | None = None,
    start=None,
    mode: str = "manual",
    step_fraction: float = 0.01,
    hold: float | None = None,
    margin: float = 0.5,
    max_per_weight: int = 300,
    grow_to: int | None = None,
    target_rms: float | None = None,
    demag_cycles: int | None = None,
) -> TuningResult:
    """Procedure 2. ``start``: the high starting weights [m/V] (default: 3x the model's weights,
    interpolated onto the thresholds). ``grow_to``: step 6, double ``N`` up to this many operators
    while the RMS of the asymptotic errors exceeds ``target_rms`` [m].

    ``demag_cycles``: each experiment first runs a decaying sine of that many cycles, which brings
    the actuator's memory (left by the previous experiment) back near the virgin state the
    staircase assumes. Default: the runner's ``demag_cycles`` (10 on a real bus, 0 on the
    simulator, where a new node starts virgin). Needs a bipolar amplifier (``v_min < 0``)."""
    model = runner.model
    v_max = model.amplifier.v_max
    if thresholds is None:
        thresholds = equidistant_thresholds(n_operators or len(model.thresholds), v_max)
    r, _ = check_thresholds(thresholds, np.ones(len(thresholds)))
    if r[0] != 0.0:
        raise ValueError(
            f"Assumption 5 broken: the first threshold must be 0, got {r[0]!r}: the feedforward "
            "of Theorem 6 needs an operator without dead band"
        )
    if r[-1] >= v_max:
        raise ValueError(
            f"threshold {r[-1]} V is not below v_max = {v_max} V: the amplifier cannot reach "
            "the section of that operator"
        )
    if demag_cycles is not None:
        if demag_cycles < 0:
            raise ValueError(f"demag_cycles must be 0 or more, got {demag_cycles}")
        runner.demag_cycles = int(demag_cycles)
    if runner.demag_cycles and model.amplifier.v_min >= 0:
        warnings.warn("demagnetisation needs a bipolar amplifier (v_min < 0): skipped", stacklevel=2)
        runner.demag_cycles = 0
    while True:
        res = _tune_weights(runner, r, start, mode, step_fraction, hold, margin, max_per_weight)
        if grow_to is None or target_rms is None:
            return res
        rms = validate(runner, res, hold)
        res.experiments = len(runner.steps)
        res.steps = list(runner.steps)
        runner.save(result=res.summary(), validation_rms=rms)
        if rms <= target_rms or r.size * 2 > grow_to:
            if rms > target_rms:
                warnings.warn(
                    f"validation RMS {rms:.3g} m still above {target_rms:.3g} m at N = {r.size} "
                    f"(grow_to = {grow_to})",
                    stacklevel=2,
                )
            return res
        r = np.array(equidistant_thresholds(r.size * 2, v_max))
        start = None


def validate(runner: Runner, res: TuningResult, hold: float | None = None) -> float:
    """Step 6's judge: RMS asymptotic error [m] of staircases at inputs *between* the tuning points
    (a quarter and three quarters into each band), which the tuning never saw."""
    model = runner.model
    a = model.amplifier
    r, w = np.array(res.thresholds), np.array(res.weights)
    ctl = tuning_controller(model, float(w[0]))
    hold = hold or settle_time(ctl.alpha, ctl.beta, float(w[0]))
    errs: list[float] = []
    for m in (0.25, 0.75):
        traj = runner.with_demag(staircase(r, w, a.v_max, hold, r.size, m), hold)
        ff = HysteresisFeedforward(r, w, a.v_min, a.v_max)
        dt, e, rec = runner(traj, ff, ctl, "validate", m)
        errs_m = asymptotic_errors(e, dt, traj.segments[-r.size :])
        runner.record(
            TuningStep(
                len(runner.steps) + 1, "validate", m, errs_m.tolist(), float(np.sqrt(np.mean(errs_m**2))), rec
            ),
            e,
        )
        errs.extend(errs_m)
    return float(np.sqrt(np.mean(np.square(errs))))


def _start_weights(model: Model, r: np.ndarray) -> np.ndarray:
    """3x the host model's weights, redistributed onto the thresholds ``r`` by slope."""
    r0 = np.asarray(model.thresholds)
    slope0 = np.cumsum(model.weights)  # branch slope in each band of the model
    band = np.clip(np.searchsorted(r0, r, side="right") - 1, 0, r0.size - 1)
    slope = slope0[band]
    w = np.diff(np.concatenate([[0.0], slope]))
    w[w <= 0] = 0.05 * slope[w <= 0]
    return 3.0 * np.abs(w)


def _tune_weights(runner, r, start, mode, step_fraction, hold, margin, max_per_weight) -> TuningResult:
    model = runner.model
    v_max = model.amplifier.v_max
    w = np.array(start, float) if start is not None else _start_weights(model, r)
    if w.size != r.size:
        raise ValueError(f"{w.size} start weights for {r.size} thresholds")
    from hil.safety import stroke
    from hil.validate import MAX_STROKE_M

    reach = stroke(r, w, model.amplifier.v_min, model.amplifier.v_max)
    if reach > MAX_STROKE_M:  # start weights in um/V: every experiment's reference beyond any stroke
        raise ValueError(
            f"the start weights (up to {float(np.max(w)):.3g} m/V) give a stroke of {reach:.3g} m, "
            f"beyond any piezo actuator ({MAX_STROKE_M:g} m): weights are in m/V"
        )
    check_inverse_model(r, w)
    k1 = float(w[0]) / 3.0  # the stiffness of the first band, as the start weights guess it
    ctl = tuning_controller(model, k1)
    min_hold = settle_time(ctl.alpha, ctl.beta, k1)
    hold = hold or min_hold
    _check_hold(hold, min_hold, model.controller.rate)
    a = model.amplifier

    def evaluate_factory(j: int):
        def evaluate(wj: float) -> float:
            trial = w.copy()
            trial[j] = wj
            traj = runner.with_demag(staircase(r, trial, v_max, hold, j + 1, margin), hold)
            ff = HysteresisFeedforward(r, trial, a.v_min, a.v_max)
            dt, e, rec = runner(traj, ff, ctl, f"w{j + 1}", wj)
            errs = asymptotic_errors(e, dt, traj.segments[-(j + 1) :])
            runner.record(TuningStep(len(runner.steps) + 1, f"w{j + 1}", wj, errs.tolist(), errs[-1], rec), e)
            return float(errs[-1])

        return evaluate

    res_m = model.encoder.resolution
    for j in range(r.size):
        evaluate = evaluate_factory(j)
        s = w[j]
        if mode == "manual":
            w[j] = manual_search(evaluate, s, -step_fraction * s, 0.0, max_per_weight)
        elif mode == "auto":
            w[j] = secant_search(evaluate, s, 0.6 * s, 0.5 * res_m, 1e-3 * s, 10 * s)
        else:
            raise ValueError(f"mode must be 'manual' or 'auto', got {mode!r}")
    tuned = replace(model, thresholds=r.tolist(), weights=w.tolist())
    res = TuningResult(
        "hysteresis", mode, len(runner.steps), list(runner.steps), thresholds=r.tolist(), weights=w.tolist()
    )
    return _finish(runner, res, tuned, "Procedure 2: error of each tuning step (Fig. 7)")


# --------------------------------------------------------------------------- helpers


def _check_hold(hold: float, min_hold: float, rate: float | None = None) -> None:
    if rate is not None and hold * rate > MAX_TICKS:
        raise ValueError(
            f"tuning section of {hold:.4g} s is {hold * rate:.3g} ticks at {rate:g} Hz: more than one "
            f"run may have ({MAX_TICKS:,})"
        )
    if hold < min_hold:
        raise ValueError(
            f"tuning section of {hold:.4g} s is too short to settle: the feedback needs "
            f"{min_hold:.4g} s (8 time constants of 1/(alpha + beta k))"
        )


def _check_reach(model: Model, volts: float, what: str) -> None:
    a = model.amplifier
    if not a.v_min <= volts <= a.v_max:
        raise ValueError(
            f"{what} needs about {volts:.1f} V, outside the amplifier's [{a.v_min}, {a.v_max}] V"
        )


def _finish(runner: Runner, res: TuningResult, tuned: Model | None, title: str) -> TuningResult:
    runner.close()
    if tuned is not None:
        # the tuning experiments run the PI inverse alone: the weights tuned take up what the
        # starting model's [effects.*] described (a creep, a lag), so those effects, and what a
        # diagnosis said of the old weights ([diagnosis]), do not go into the tuned model (kept,
        # an augmented model's creep was inverted twice: 15.6 nm where it tracked 1.1 nm)
        res.dropped_effects = sorted(tuned.effects)
        notes = {k: v for k, v in tuned.notes.items() if k != "diagnosis"}
        if res.dropped_effects:
            notes["meta"] = {**notes.get("meta", {}), "tuning_dropped_effects": res.dropped_effects}
        tuned = replace(tuned, effects={}, notes=notes)
        res.model_file = str(tuned.save(runner.out / "tuned_model.toml"))
    path = runner.out / "tuning_errors.png"
    res.plot = str(plots.tuning_errors(path, runner.steps, runner.traces, 1.0 / runner.rate, title))
    LOG.info("tuning %s: %d experiments, result in %s", res.kind, res.experiments, runner.out)
    runner.save(result=res.summary())
    return res

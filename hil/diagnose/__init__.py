"""Sim-to-real gap diagnosis: where the gap lies, which unmodelled effect causes it, how far it
shrinks once that effect is added, judged on data the fit never saw.

1. Replay the recorded input ``u`` through the nominal simulator (``hil.physics``, the same chain
   as ``firmware_sim``) and form the residual ``y - y_sim`` (less a fitted sensor offset).
2. Where: rank segments of the motion by their share of the squared residual, label their regime,
   compare the residual's spectrum to the noise floor, correlate it with ``u`` and its rate.
3. Which: every candidate (``weights`` re-fitted, and each module of ``hil.effects``) is added alone
   to the nominal model, fitted on the training samples and scored on held-out samples (the
   ``--validate`` recording, or ``holdout`` of this one in interleaved blocks the fit never sees).
   A candidate is accepted only when (a) the held-out RMS falls by at least ``min_shrink`` and
   (b) the Bayesian information criterion on the training part, counted with the effective number
   of independent samples of an autocorrelated residual, improves. Effects are added while they
   keep paying, by a small beam search (the best few models grow one effect at a time), and a
   set of two or more is refitted effect by effect.
4. How far: held-out RMS before and after, the fraction of the gap above the noise floor that is
   closed, overall and per region.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from hil.diagnose.fit import CANDIDATES, Chain, Fit, fit_candidate
from hil.diagnose.where import by_regime, cross_correlation, integrated_time, noise_floor, spectrum, where
from hil.errors import DiagnosisError
from hil.model import Model
from hil.recording import Recording

__all__ = ["CANDIDATES", "diagnose", "DiagnosisError"]

AT_FLOOR = 1.3  # a held-out RMS within this factor of the noise floor is "at the noise floor"
BEAM = 3  # models kept per step of the search


@dataclass
class _State:
    fit: Fit
    pred: np.ndarray
    rms: float  # held-out
    path: list
    names: frozenset


def _refit(st: _State, chain: Chain, y, train, score, root) -> _State:
    """Refit each accepted effect given the others (two passes): effects found one after the other
    were each fitted with the later ones missing."""
    fit = st.fit
    order = [r["effect"] for r in st.path]
    sse = float(np.sum((y[train] - st.pred[train]) ** 2))
    for _ in range(2):
        for name in order:
            others = [e for e in fit.effects if e.name != name]
            w = np.asarray(chain.actuator.pi.weights) if name == "weights" else fit.weights
            try:
                new = fit_candidate(name, chain, y, train, w, others)
            except (ValueError, np.linalg.LinAlgError, FloatingPointError):
                continue
            pred = new.predict(chain) + new.offset
            new_sse = float(np.sum((y[train] - pred[train]) ** 2))
            if new_sse < sse:
                fit, sse = new, new_sse
    if fit is st.fit:
        return st
    _, pred, rms = score(fit, root)
    return _State(fit, pred, rms, st.path, st.names)


def _final_params(fit: Fit, name: str) -> dict:
    """The parameters of effect ``name`` in the final model (they may have been refitted)."""
    if name == "weights":
        return {"weights": [float(w) for w in fit.weights]}
    return _jsonable(next(e.params for e in fit.effects if e.name == name))


def _check(rec: Recording, model: Model) -> None:
    a = model.amplifier
    lo, hi = float(np.min(rec.u)), float(np.max(rec.u))
    tol = 0.01 * (a.v_max - a.v_min)
    if lo < a.v_min - tol or hi > a.v_max + tol:
        raise DiagnosisError(
            f"{rec.source}: the recorded input spans [{lo:.4g}, {hi:.4g}] V, outside the model's "
            f"amplifier range [{a.v_min}, {a.v_max}] V ({model.source}): wrong model file?"
        )
    if rec.t.size < 200:
        raise DiagnosisError(f"{rec.source}: {rec.t.size} samples are too few to diagnose (need 200)")


def holdout_mask(n: int, fraction: float, blocks: int) -> np.ndarray:
    """Training mask: ``blocks`` held-out blocks spread evenly over the record, ``fraction`` of it
    in all, so that every part of the motion is both fitted and checked."""
    if not 0 < fraction < 1:
        raise DiagnosisError(f"holdout fraction must be in (0, 1), got {fraction}")
    train = np.ones(n, bool)
    length = int(round(fraction * n / blocks))
    for b in range(blocks):
        start = int(round((b + 0.5) * n / blocks - length / 2))
        train[max(0, start) : start + length] = False
    return train


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else 0.0


def _gap(rms: float, floor: float) -> float:
    return math.sqrt(max(rms * rms - floor * floor, 0.0))


def diagnose(
    rec: Recording,
    model: Model,
    validate: Recording | None = None,
    *,
    holdout: float = 0.3,
    blocks: int = 3,
    warmup: float = 0.0,
    min_shrink: float = 0.05,
    candidates: tuple[str, ...] = CANDIDATES,
    lag: int | None = None,
) -> dict:
    """Diagnose ``rec`` against ``model``; see the module docstring. Returns a JSON-able dict (plus
    ``_arrays`` for plotting and ``_model`` for the augmented model).

    ``warmup`` [s]: the start of a recording whose initial hysteresis state is unknown; it is
    simulated (the model's memory builds up) but neither fitted nor scored.
    """
    _check(rec, model)
    if validate is not None:
        _check(validate, model)
    lag = int(rec.meta.get("y_lag_samples", 0)) if lag is None else lag
    chain = Chain(model, rec.t, rec.u, lag)
    y = rec.y
    n = y.size
    w0 = np.asarray(model.weights, float)
    if validate is None:
        mask = holdout_mask(n, holdout, blocks)
        live = rec.t - rec.t[0] >= warmup
        train, held = np.flatnonzero(mask & live), np.flatnonzero(~mask & live)
        vchain, yv = chain, y
    else:
        train = np.flatnonzero(rec.t - rec.t[0] >= warmup)
        held = np.flatnonzero(validate.t - validate.t[0] >= warmup)
        vchain = Chain(model, validate.t, validate.u, int(validate.meta.get("y_lag_samples", lag)))
        yv = validate.y

    def evaluate(fit: Fit) -> tuple[np.ndarray, np.ndarray]:
        """Prediction on this recording and on the held-out samples."""
        pred = fit.predict(chain) + fit.offset
        if validate is None:
            return pred, pred[held]
        pv = fit.predict(vchain)
        return pred, pv + np.mean(yv - pv)  # a new recording: its own sensor zero

    nominal = Fit("nominal", {}, [], w0, 0.0, 0, lambda ch: ch.run(w0))
    nominal.offset = float(np.mean(y[train] - chain.run(w0)[train]))
    pred0, held0 = evaluate(nominal)
    resid0 = y - pred0
    floor = noise_floor(resid0, chain.dt, model.encoder.resolution)
    tau = integrated_time(resid0[train])
    n_eff = max(train.size / tau, 10.0)

    def bic(fit_pred: np.ndarray, k: int) -> float:
        sse = float(np.sum((y[train] - fit_pred[train]) ** 2)) + 1e-300
        return n_eff * math.log(sse / n_eff) + k * math.log(n_eff)

    rms_nominal_held = _rms(yv[held] - held0)

    def score(fit: Fit, parent: _State) -> tuple[dict, np.ndarray, float]:
        pred, pheld = evaluate(fit)
        rms_after = _rms(yv[held] - pheld)
        row = {
            "effect": fit.name,
            "params": _jsonable(fit.params),
            "rms_before": parent.rms,
            "rms_after": rms_after,
            "shrink": 1.0 - rms_after / parent.rms if parent.rms > 0 else 0.0,
            "delta_bic": bic(pred, fit.n_params + 1) - bic(parent.pred, 1),
            "n_params": fit.n_params,
        }
        row["accepted"] = row["shrink"] >= min_shrink and row["delta_bic"] < 0
        return row, pred, rms_after

    # beam search over sets of effects: each step adds one candidate to one of the best few models,
    # and only steps that pay (held-out shrink and information criterion) are kept
    root = _State(nominal, pred0, rms_nominal_held, [], frozenset())
    beam, best, first_round = [root], root, []
    while beam:
        grown: dict[frozenset, _State] = {}
        for st in beam:
            if st.rms <= AT_FLOOR * floor:
                continue
            for name in candidates:
                if name in st.names:
                    continue
                try:
                    fit = fit_candidate(name, chain, y, train, st.fit.weights, st.fit.effects)
                except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
                    if st is root:
                        first_round.append({"effect": name, "error": str(exc)})
                    continue
                row, pred, rms = score(fit, st)
                if st is root:
                    first_round.append(row)
                if row["accepted"]:
                    key = st.names | {name}
                    if key not in grown or rms < grown[key].rms:
                        grown[key] = _State(fit, pred, rms, [*st.path, row], key)
        beam = sorted(grown.values(), key=lambda x: x.rms)[:BEAM]
        if beam and beam[0].rms < best.rms:
            best = beam[0]
    if len(best.names) > 1:
        best = _refit(best, chain, y, train, score, root)
    single = {r["effect"]: r.get("shrink", -1.0) for r in first_round}
    accepted = [dict(r, params=_final_params(best.fit, r["effect"])) for r in best.path]
    accepted.sort(key=lambda r: single.get(r["effect"], -1.0), reverse=True)
    cur_pred, cur_rms, current = best.pred, best.rms, best.fit

    if rms_nominal_held <= AT_FLOOR * floor:
        verdict = "none"
    elif not accepted:
        verdict = "unexplained"
    else:
        verdict = accepted[0]["effect"]

    resid_after = y - cur_pred
    live = np.zeros(n, bool)
    live[train] = True
    if validate is None:
        live[held] = True
    regions = where(rec.t, rec.u, np.where(live, resid0, 0.0))
    for reg in regions:
        s, e = reg.pop("_slice")
        reg["rms_after"] = _rms(resid_after[s:e])
        in_held = np.isin(np.arange(s, e), held).mean() if validate is None else 0.0
        reg["held_out_fraction"] = float(in_held)
    gap_before, gap_after = _gap(rms_nominal_held, floor), _gap(cur_rms, floor)
    spec0 = spectrum(resid0, chain.dt, floor)
    spec1 = spectrum(resid_after, chain.dt, floor)
    augmented = _augmented(model, current)
    return {
        "verdict": verdict,
        "effects": [a["effect"] for a in accepted],
        "candidates": first_round,
        "greedy": accepted,
        "where": regions,
        "by_regime": by_regime(rec.t, rec.u, resid0),
        "how_far": {
            "rms_before": rms_nominal_held,
            "rms_after": cur_rms,
            "shrink": 1.0 - cur_rms / rms_nominal_held if rms_nominal_held > 0 else 0.0,
            "noise_floor": floor,
            "gap_before": gap_before,
            "gap_after": gap_after,
            "gap_closed": 1.0 - gap_after / gap_before if gap_before > 0 else 0.0,
            "remaining_over_floor": cur_rms / floor if floor > 0 else None,
            "held_out": "validation recording"
            if validate is not None
            else f"{holdout:.0%} of the recording in {blocks} interleaved blocks",
            "by_regime_after": by_regime(rec.t, rec.u, resid_after),
        },
        "spectrum": {k: v for k, v in spec0.items() if k not in ("f", "psd")},
        "cross_correlation": cross_correlation(resid0, rec.u, chain.dt),
        "offset_m": current.offset,
        "lag_samples": lag,
        "effective_samples": n_eff,
        "_arrays": {
            "t": rec.t,
            "u": rec.u,
            "y": y,
            "y_nominal": pred0,
            "y_after": cur_pred,
            "residual": resid0,
            "residual_after": resid_after,
            "f": spec0["f"],
            "psd": spec0["psd"],
            "psd_after": spec1["psd"],
            "floor_psd": spec0["floor_psd"],
            "held": held if validate is None else np.array([], int),
        },
        "_model": augmented,
    }


def _augmented(model: Model, fit: Fit) -> Model:
    effects = dict(model.effects)
    for eff in fit.effects:
        effects[eff.name] = _jsonable(eff.params)
    notes = dict(model.notes)
    notes["meta"] = {**notes.get("meta", {}), "diagnosis_sensor_offset_m": fit.offset}
    return replace(
        model,
        weights=[float(w) for w in fit.weights],
        effects=effects,
        notes=notes,
        source=f"{model.source} (augmented by hil diagnose)",
    )


def _jsonable(params: dict) -> dict:
    out = {}
    for k, v in params.items():
        if isinstance(v, list | tuple | np.ndarray):
            out[k] = [float(x) for x in v]
        else:
            out[k] = float(v)
    return out


def public(result: dict) -> dict:
    """The result without its arrays and model object (what ``--json`` prints)."""
    return {k: v for k, v in result.items() if not k.startswith("_")}


def write_model(result: dict, path: str | Path) -> Path:
    return result["_model"].save(path)

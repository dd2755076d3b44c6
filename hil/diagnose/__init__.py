"""Sim-to-real gap diagnosis: where the gap lies, which unmodelled effect causes it, how far it
shrinks once that effect is added, judged on data the fit never saw.

1. Replay the recorded input ``u`` through the nominal simulator (``hil.physics``, the same chain
   as ``firmware_sim``) and form the residual ``y - y_sim`` (less a fitted sensor offset).
2. Where: rank segments of the motion by their share of the squared residual, label their regime,
   compare the residual's spectrum to the noise floor, correlate it with ``u`` and its rate.
3. Which: every candidate (``weights`` re-fitted, and each module of ``hil.effects``) is added alone
   to the nominal model, fitted on the training samples and scored on held-out samples (the
   ``--validate`` recording, or the last ``holdout`` fraction of this one). A candidate is accepted
   only when (a) the held-out RMS falls by at least ``min_shrink`` and (b) the Bayesian information
   criterion on the training part, counted with the effective number of independent samples of an
   autocorrelated residual, improves. Accepted effects are added greedily while they keep paying.
4. How far: held-out RMS before and after, the fraction of the gap above the noise floor that is
   closed, overall and per region.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from hil.diagnose.fit import CANDIDATES, Chain, Fit, fit_candidate
from hil.diagnose.where import by_regime, cross_correlation, integrated_time, noise_floor, spectrum, where
from hil.model import Model
from hil.recording import Recording

__all__ = ["CANDIDATES", "diagnose", "DiagnosisError"]

AT_FLOOR = 1.3  # a held-out RMS within this factor of the noise floor is "at the noise floor"


class DiagnosisError(ValueError):
    """A recording and model that cannot be diagnosed together; the message names the problem."""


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
    min_shrink: float = 0.05,
    candidates: tuple[str, ...] = CANDIDATES,
    lag: int | None = None,
) -> dict:
    """Diagnose ``rec`` against ``model``; see the module docstring. Returns a JSON-able dict (plus
    ``_arrays`` for plotting and ``_model`` for the augmented model)."""
    _check(rec, model)
    if validate is not None:
        _check(validate, model)
    lag = int(rec.meta.get("y_lag_samples", 0)) if lag is None else lag
    chain = Chain(model, rec.t, rec.u, lag)
    y = rec.y
    n = y.size
    w0 = np.asarray(model.weights, float)
    if validate is None:
        n_train = int(round((1 - holdout) * n))
        train, held = slice(0, n_train), slice(n_train, n)
        vchain, yv = chain, y
    else:
        train, held = slice(0, n), slice(0, validate.y.size)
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
    n_eff = max((train.stop - train.start) / tau, 10.0)

    def bic(fit_pred: np.ndarray, k: int) -> float:
        sse = float(np.sum((y[train] - fit_pred[train]) ** 2)) + 1e-300
        return n_eff * math.log(sse / n_eff) + k * math.log(n_eff)

    current, cur_pred = nominal, pred0
    rms_nominal_held = _rms(yv[held] - held0)
    cur_rms = rms_nominal_held
    accepted: list[dict] = []
    first_round: list[dict] = []
    rounds = 0
    remaining = list(candidates)
    while remaining and cur_rms > AT_FLOOR * floor:
        rounds += 1
        scored = []
        for name in remaining:
            try:
                fit = fit_candidate(name, chain, y, train, current.weights, current.effects)
            except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
                scored.append((name, None, {"effect": name, "error": str(exc)}))
                continue
            pred, pheld = evaluate(fit)
            rms_after = _rms(yv[held] - pheld)
            row = {
                "effect": name,
                "params": _jsonable(fit.params),
                "rms_before": cur_rms,
                "rms_after": rms_after,
                "shrink": 1.0 - rms_after / cur_rms if cur_rms > 0 else 0.0,
                "delta_bic": bic(pred, fit.n_params + 1) - bic(cur_pred, 1),
                "n_params": fit.n_params,
            }
            row["accepted"] = row["shrink"] >= min_shrink and row["delta_bic"] < 0
            scored.append((name, (fit, pred, pheld), row))
        if rounds == 1:
            first_round = [r for _, _, r in scored]
        ok = [(n_, f, r) for n_, f, r in scored if f is not None and r["accepted"]]
        if not ok:
            break
        name, (fit, pred, _), row = max(ok, key=lambda x: x[2]["shrink"])
        accepted.append(row)
        current, cur_pred, cur_rms = fit, pred, row["rms_after"]
        remaining.remove(name)

    if rms_nominal_held <= AT_FLOOR * floor:
        verdict = "none"
    elif not accepted:
        verdict = "unexplained"
    else:
        verdict = accepted[0]["effect"]

    resid_after = y - cur_pred
    regions = where(rec.t, rec.u, resid0)
    for reg in regions:
        s, e = reg.pop("_slice")
        reg["rms_after"] = _rms(resid_after[s:e])
        reg["held_out"] = validate is None and s >= train.stop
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
            else f"last {holdout:.0%} of the recording",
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
            "train_end": train.stop if validate is None else n,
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

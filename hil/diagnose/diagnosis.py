"""``diagnose``: replay, where, which and how far, wired together (see ``hil.diagnose``)."""

from __future__ import annotations

import math

import numpy as np
from threadpoolctl import threadpool_limits

from hil.diagnose.fit import CANDIDATES, Chain, Fit, Problem
from hil.diagnose.pays import real_and_matters, transfer
from hil.diagnose.result import Diagnosis, augmented
from hil.diagnose.roles import Roles, check_recording, check_warmup, fill_missed_ticks, make_roles, unmeasured
from hil.diagnose.search import AT_FLOOR, SearchResult, rms, search
from hil.diagnose.state import choose, estimate_states, memory_horizon
from hil.diagnose.where import by_regime, cross_correlation, integrated_time, noise_floor, spectrum, where
from hil.errors import DiagnosisError
from hil.model import Model
from hil.recording import Recording

# a validation recording's start state is fitted and judged on its offset samples alone (no
# others may be touched): kept only when it closes at least this share of the gap above the floor
# there. A state an earlier run left closed 99 % of it on the truth rig; the small state that took
# up part of a weight error of another PI grid (a model's own misfit) closed 18 %
VALIDATION_STATE_SHARE = 0.5
NOISE_CORRELATION = 0.3  # a residual nothing explains that follows neither u nor its rate closer is noise
# ... when it is also within this many noise floors on the select data (slow sensor noise of a few
# floors); a residual far above the floor that nothing explains is ``unexplained``, never ``none``
# (an ambient drift of tens of nm over a 1 nm floor is not sensor noise)
NOISE_SIZE = 5.0


def _gap(r: float, floor: float) -> float:
    return math.sqrt(max(r * r - floor * floor, 0.0))


# a start state that takes the nominal's select RMS below this share of the virgin state's explains
# most of its misfit: it is judged with the first round's effect beside it as well
STATE_EXPLAINS = 0.5


def _fit_start_state(
    model: Model, rec: Recording, chain: Chain, roles: Roles, floor: float, min_shrink: float
) -> tuple[np.ndarray | None, dict]:
    """The fit recording's play state at its start (``hil.diagnose.state``), for the model's own
    weights and its offset on the fit samples (a weight refit beside it trades weights for states):
    fitted on the fit samples, each order kept when it pays on the select samples and improves the
    BIC on the fit samples."""
    w0 = np.asarray(model.weights, float)
    fit, sel = roles.fit, roles.select
    preds: dict[bytes, np.ndarray] = {}

    def pred(z: np.ndarray) -> np.ndarray:
        if z.tobytes() not in preds:
            p = chain.at_state(z).run(w0)
            preds[z.tobytes()] = p + float(np.mean(rec.y[fit] - p[fit]))
        return preds[z.tobytes()]

    def sse(z: np.ndarray) -> float:
        e = rec.y[fit] - pred(z)[fit]
        return float(e @ e)

    a, r = model.amplifier, np.asarray(model.thresholds, float)
    states = estimate_states(sse, float(chain.v[0]), r, a.v_min, a.v_max)
    k, r_k = choose(states, lambda z: rec.y[sel] - pred(z)[sel], floor, min_shrink)
    e0, e1 = rec.y[fit] - pred(states[0])[fit], rec.y[fit] - pred(states[k])[fit]
    n = max(fit.size / integrated_time(e1), 10.0)
    d_bic = n * math.log((e1 @ e1 + 1e-300) / (e0 @ e0 + 1e-300)) + k * math.log(n)
    if d_bic >= 0:
        k = 0
    summary = {
        "virgin": k == 0,
        "state_V": [float(x) for x in states[k]],
        "virgin_V": [float(x) for x in states[0]],
        "extremes_of_the_earlier_run": k,  # the order: 0 virgin, 1 or 2 dominant extremes
        "select_rms_virgin": rms(rec.y[sel] - pred(states[0])[sel]),
        "select_rms": rms(rec.y[sel] - pred(states[k])[sel]),
        "delta_bic": d_bic,
    }
    return (states[k] if k else None), summary


def _validation_start_state(
    model: Model,
    validate: Recording,
    chain: Chain,
    final: Fit,
    rows: np.ndarray,
    floor: float,
    min_shrink: float,
) -> tuple[np.ndarray | None, dict]:
    """The validation recording's play state at its start, for the chosen model ``final``, fitted
    and judged on its offset samples ``rows`` only (with its offset; report samples untouched)."""
    resids: dict[bytes, np.ndarray] = {}

    def resid(z: np.ndarray) -> np.ndarray:
        if z.tobytes() not in resids:
            p = final.predict(chain.at_state(z))
            e = validate.y[rows] - p[rows]
            resids[z.tobytes()] = e - np.mean(e)
        return resids[z.tobytes()]

    a, r = model.amplifier, np.asarray(model.thresholds, float)
    states = estimate_states(lambda z: float(np.sum(resid(z) ** 2)), float(chain.v[0]), r, a.v_min, a.v_max)
    # fitted and judged on the same few samples: kept only when it explains most of the misfit
    # there (``VALIDATION_STATE_SHARE``)
    k, r_k = choose(states, resid, floor, VALIDATION_STATE_SHARE)
    summary = {
        "virgin": k == 0,
        "state_V": [float(x) for x in states[k]],
        "extremes_of_the_earlier_run": k,
        "offset_rows_rms_virgin": rms(resid(states[0])),
        "offset_rows_rms": rms(r_k),
    }
    return (states[k] if k else None), summary


def diagnose(
    rec: Recording,
    model: Model,
    validate: Recording | None = None,
    *,
    warmup: float = 0.0,
    min_shrink: float = 0.05,
    candidates: tuple[str, ...] = CANDIDATES,
    lag: int | None = None,
    select_pieces: int = 1,
    select_balanced: bool = True,
) -> Diagnosis:
    """Diagnose ``rec`` against ``model``; held-out figures on ``validate`` (another recording of
    the same rig, any trajectory) or on the final block of ``rec``.

    ``warmup`` [s]: the start of each recording, simulated (the model's memory builds up) but
    neither fitted nor scored. Each recording's play state at its start is the virgin one, or the
    state an earlier run left, estimated when it pays (``start_state``; ``hil.diagnose.state``).
    ``select_pieces``: each select block as this many short pieces spread over the recording (1,
    the default: one contiguous block; ``make_roles``), for the benchmark's study of the layout.
    ``select_balanced``: a contiguous select block that sees far more or far less of the input's
    fast changes than its share is moved within its quarter to one that sees its share
    (``balanced_starts``); False keeps every block at its fixed place (the layout before
    2026-12-24, on which the rules' own tests show the case each rule was shaped on).
    """
    # one BLAS thread: the fits' matrices are small, and a threaded BLAS spends more on its threads
    # than it saves (a 40 s recording at 1 kHz: 30.2 s with 2 threads, 24.5 s with one, on 2 cores);
    # the results are the same to the bit
    with threadpool_limits(limits=1, user_api="blas"):
        return _diagnose(
            rec,
            model,
            validate,
            warmup=warmup,
            min_shrink=min_shrink,
            candidates=candidates,
            lag=lag,
            select_pieces=select_pieces,
            select_balanced=select_balanced,
        )


def _diagnose(
    rec: Recording,
    model: Model,
    validate: Recording | None,
    *,
    warmup: float,
    min_shrink: float,
    candidates: tuple[str, ...],
    lag: int | None,
    select_pieces: int,
    select_balanced: bool,
) -> Diagnosis:
    unknown = set(candidates) - set(CANDIDATES)
    if unknown:
        raise DiagnosisError(f"unknown candidate(s) {sorted(unknown)}; known: {', '.join(CANDIDATES)}")
    rec, filled = fill_missed_ticks(rec)
    check_recording(rec, model)
    check_warmup(warmup, rec)
    filled_v = None
    if validate is not None:
        validate, filled_v = fill_missed_ticks(validate)
        check_recording(validate, model, "validation recording")
        check_warmup(warmup, validate)
        dt, dtv = float(np.median(np.diff(rec.t))), float(np.median(np.diff(validate.t)))
        if abs(dtv - dt) > 0.01 * dt:
            raise DiagnosisError(
                f"{validate.source}: sampled every {dtv:.6g} s, {rec.source} every {dt:.6g} s: "
                "--validate needs a recording at the same rate"
            )
    lag = int(rec.meta.get("y_lag_samples", 0)) if lag is None else int(lag)
    if lag < 0 or lag > rec.t.size // 10:
        raise DiagnosisError(f"--lag must be between 0 and a tenth of the recording, got {lag}")
    chain = Chain(model, rec.t, rec.u, lag)
    y = rec.y
    horizon, vchain0 = 0, None
    if validate is not None:  # where its input has wiped the start state of the plays it wipes
        vchain0 = Chain(model, validate.t, validate.u, int(validate.meta.get("y_lag_samples", lag)))
        horizon = memory_horizon(vchain0.v, np.asarray(model.thresholds, float))
    tv = None if validate is None else validate.t
    roles = make_roles(
        rec.t,
        warmup,
        tv,
        pieces=select_pieces,
        horizon=horizon,
        balance_on=rec.u if select_balanced else None,
    ).without(
        unmeasured(rec, filled),
        None if validate is None or filled_v is None else unmeasured(validate, filled_v),
    )
    mrows = roles.model_rows

    # the noise floor from the fit recording, without report data
    nominal_v = Problem(chain, y, np.asarray(model.weights, float)).finish(
        Fit(frozenset(), np.asarray(model.weights, float), [], 0.0, {}, 0), mrows
    )
    stop = int(mrows[-1]) + 1
    start = int(mrows[0])
    floor = noise_floor((y - nominal_v.pred)[start:stop], chain.dt, model.encoder.resolution)

    def run_search(chain: Chain) -> tuple[Problem, Fit, np.ndarray, dict, dict, SearchResult]:
        prob = Problem(chain, y, np.asarray(model.weights, float))
        nominal0 = prob.finish(Fit(frozenset(), prob.w0, [], 0.0, {}, 0), mrows)
        resid0 = y - nominal0.pred
        spec0 = spectrum(resid0[start:stop], chain.dt, floor)
        hint = {"peak_hz": spec0["peak_hz"]}
        prob.select = roles.select
        sr = search(prob, roles, tuple(candidates), min_shrink=min_shrink, floor=floor, hint=hint)
        return prob, nominal0, resid0, spec0, hint, sr

    prob, nominal0, resid0, spec0, hint, sr = run_search(chain)
    # where an earlier run left the plays (``hil.diagnose.state``): a state that pays beyond the
    # virgin one (the model's weights held) and, with the weights refitted beside it, beyond the
    # best candidate of the search's first round (a small state takes up a creep's start or a weight
    # error, which the effect explains better). A state that explains most of the nominal's misfit
    # (``STATE_EXPLAINS``) is judged with that candidate's effect refitted beside it too: a weight
    # refit beside a resonance took up a remanent state on a staircase (418 -> 19 nm with the
    # weights held) and missed the other recording by 300 nm; a state that took up 19 % of another
    # threshold grid's misfit beside a rate law is not one. With it the chain starts there and the
    # search runs again
    state, start_state = _fit_start_state(model, rec, chain, roles, floor, min_shrink)
    if state is not None:
        sel = roles.select
        on_state = chain.at_state(state)
        best = sr.best_first

        def beyond_best(names: frozenset) -> bool:
            f = Problem(on_state, y, np.asarray(model.weights, float)).fit(
                names, roles.fit, {}, hint, start=best.theta or None
            )
            return bool(real_and_matters(y[sel] - best.pred[sel], y[sel] - f.pred[sel], floor, min_shrink))

        beyond = beyond_best(frozenset({"weights"}))
        most = start_state["select_rms"] < STATE_EXPLAINS * start_state["select_rms_virgin"]
        if not beyond and most and best.names - {"weights"}:
            beyond = beyond_best(frozenset({"weights"}) | best.names)
            start_state["judged_beside"] = sorted(best.names - {"weights"})
        start_state["beyond_the_first_round"] = beyond
        if beyond:
            chain = on_state
            prob, nominal0, resid0, spec0, hint, sr = run_search(chain)
        else:
            start_state.update(virgin=True, state_V=start_state["virgin_V"], extremes_of_the_earlier_run=0)
    n_eff = sr.n_eff

    vchain = None
    states = {"recording": start_state}
    if validate is not None:
        assert roles.offset_validate is not None and vchain0 is not None, "set with a validation recording"
        state_v, states["validation"] = _validation_start_state(
            model, validate, vchain0, sr.final, roles.offset_validate, floor, min_shrink
        )
        vchain = vchain0.at_state(state_v)

    def report_rms(f: Fit) -> float:
        if validate is None or vchain is None:  # both or neither
            return rms(y[roles.report] - f.pred[roles.report])
        pv = f.predict(vchain)
        off = float(np.mean(validate.y[roles.offset_validate] - pv[roles.offset_validate]))
        idx = roles.report_validate
        return rms(validate.y[idx] - pv[idx] - off)

    def select_rms(f: Fit) -> float:
        return rms(y[roles.select] - f.pred[roles.select])

    # each accepted name's own contribution (fits on the fit samples: select and report both unseen)
    names = sr.names
    theta = sr.final.theta
    contributions = []
    for name in sorted(names):
        if name == "weights":
            alone, ref = sr.base, sr.nominal
        else:
            alone = prob.fit(frozenset({"weights", name}), roles.fit, theta, hint)
            ref = sr.base
        without = prob.fit(names - {name}, roles.fit, theta, hint)
        contributions.append(
            {
                "effect": name,
                "params": sr.final.params(name),
                "alone_shrink_select": 1 - select_rms(alone) / select_rms(ref),
                "alone_shrink_report": 1 - report_rms(alone) / report_rms(ref),
                "loss_without_select": select_rms(without) / select_rms(sr.final) - 1,
                # its own part of the select RMS [m]: what the rest leaves that it explains
                "own_select_rms": math.sqrt(max(select_rms(without) ** 2 - select_rms(sr.final) ** 2, 0.0)),
                "loss_without_report": report_rms(without) / report_rms(sr.final) - 1,
            }
        )
    contributions.sort(key=lambda c: (c["effect"] == "weights", -c["loss_without_select"]))
    effects = [c["effect"] for c in contributions]

    # the chosen model refitted on fit and select together; report still untouched
    if "asymmetry" in names:  # its dead zones as fine as the data pay for (fitted without select)
        theta = {**theta, "asymmetry": prob.asymmetry_knots(names, roles.fit, theta)}
    final = prob.fit(names, mrows, theta, hint, ridge=sr.final.ridge) if names else nominal0
    base_m = prob.fit(frozenset({"weights"}), mrows, {}, hint, ridge=sr.base.ridge)
    rms_before, rms_after, rms_weights = report_rms(nominal0), report_rms(final), report_rms(base_m)

    physical = [e for e in effects if e != "weights"]
    sel_nominal = select_rms(sr.nominal)
    xc = cross_correlation(resid0[start:stop], rec.u[start:stop], chain.dt)
    follows_input = max(xc["u"]["max_abs"], xc["rate"]["max_abs"]) >= NOISE_CORRELATION
    if physical:
        verdict = physical[0]
    elif "weights" in effects:
        verdict = "weights"
    elif sel_nominal <= AT_FLOOR * floor or (not follows_input and sel_nominal <= NOISE_SIZE * floor):
        verdict = "none"
    else:
        verdict = "unexplained"

    resid_after = y - final.pred
    live = np.zeros(y.size, bool)
    live[start:] = True
    regions = where(rec.t, rec.u, np.where(live, resid0, 0.0))
    rep = set(roles.report.tolist())
    for reg in regions:
        s, e = reg.pop("_slice")
        reg["rms_after"] = rms(resid_after[s:e])
        reg["report_fraction"] = float(np.mean([k in rep for k in range(s, e)])) if rep else 0.0
    spec1 = spectrum(resid_after[start:stop], chain.dt, floor)
    gap_before, gap_after = _gap(rms_before, floor), _gap(rms_after, floor)
    how_far = {
        "rms_before": rms_before,
        "rms_weights_only": rms_weights,
        "rms_after": rms_after,
        "shrink": 1.0 - rms_after / rms_before if rms_before > 0 else 0.0,
        "shrink_beyond_weights": 1.0 - rms_after / rms_weights if rms_weights > 0 else 0.0,
        "noise_floor": floor,
        "gap_before": gap_before,
        "gap_after": gap_after,
        "gap_closed": 1.0 - gap_after / gap_before if gap_before > 0 else 0.0,
        "remaining_over_floor": rms_after / floor if floor > 0 else None,
        "held_out": "validation recording"
        if validate is not None
        else "the final 20 % of the recording (no choice made on it)",
        "by_regime_after": by_regime(rec.t, rec.u, resid_after),
    }
    # transfer honesty: the report data chose nothing, but say whether the choice holds there
    # (None: no correction was chosen)
    shrink_w = 1.0 - rms_weights / rms_before if rms_before > 0 else 0.0
    shrink_r = 1.0 - rms_after / rms_before if rms_before > 0 else 0.0  # how_far["shrink"]
    sel_final = select_rms(sr.final) if names else sel_nominal
    tr = transfer(1.0 - sel_final / sel_nominal if sel_nominal > 0 else 0.0, shrink_r, shrink_w)
    how_far["transfer"] = tr
    transfers = tr["transfers"] if effects else None
    held = roles.report if vchain is None else np.array([], int)
    return Diagnosis(
        verdict=verdict,
        effects=effects,
        transfers=transfers,
        candidates=sr.first_round,
        steps=[
            *sr.steps,
            *sr.tried,
            *sr.eliminated,
            *([dict(sr.weights_row, step="weights refit needed?")] if sr.weights_row else []),
        ],
        contributions=contributions,
        how_far=how_far,
        start_state=states,
        roles={
            **roles.summary(rec.t, None if validate is None else validate.t),
            # rows of ticks the loop missed, put back (u held, y interpolated), and stale ticks (y
            # held): in no role
            "stale_ticks_left_out": {
                "recording": int(np.sum(unmeasured(rec, filled) & ~filled)),
                **(
                    {"validation": int(np.sum(unmeasured(validate, filled_v) & ~filled_v))}
                    if validate is not None and filled_v is not None
                    else {}
                ),
            },
            "missed_ticks_filled": {
                "recording": int(filled.sum()),
                **({"validation": int(filled_v.sum())} if filled_v is not None else {}),
            },
        },
        where=regions,
        by_regime=by_regime(rec.t, rec.u, resid0),
        spectrum={k: v for k, v in spec0.items() if k not in ("f", "psd")},
        cross_correlation=xc,
        offset_m=final.offset,
        lag_samples=lag,
        effective_samples=n_eff,
        model=augmented(model, final, how_far, verdict, transfers, sample_rate=1.0 / chain.dt),
        arrays={
            "t": rec.t,
            "u": rec.u,
            "y": y,
            "y_nominal": nominal0.pred,
            "y_after": final.pred,
            "residual": resid0,
            "residual_after": resid_after,
            "f": spec0["f"],
            "psd": spec0["psd"],
            "psd_after": spec1["psd"],
            "floor_psd": spec0["floor_psd"],
            "held": held,
        },
    )

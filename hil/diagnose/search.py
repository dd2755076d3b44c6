"""The search over candidate sets, judged on the select samples only.

Every candidate is a re-identification: the PI weights and the effect fitted jointly (``fit.py``).
``weights`` alone is the base every effect must beat. ``thresholds`` (the PI on a denser grid) is a
refit of the loop as the weights' is, held to the same rules (half the blocks, ``REFIT_SHARE``
beside another effect, beyond its ``ROLLS``). A drift of a degree above one (a curve in time) is
tested at rest along its own curve (``AtRest.along``) where a ramp is tested by its slope. A name
(an effect, or the weights' own refit) *pays* beyond a parent set when, on the select samples:

- it is **real**: the drop of the select mean square error is at least ``Z_MIN`` standard errors
  of what the sensor noise could do (``mse_drop``);
- it **matters**: it closes at least ``min_shrink`` of the remaining gap above the noise floor,
  ``sqrt(mse - floor^2)`` (far above the floor this is a ``min_shrink`` cut of the RMS; near the
  floor a second effect that removes most of what is left still counts);
- it is **everywhere**: it beats the parent in three of every four select blocks above the floor;
  the weights' own refit in half of them (refitted at thresholds that cannot follow the loop, the PI
  trades error between its parts: a re-identification of the whole loop, not a shape fitted to some
  blocks); a drift in all of them, or else **at rest**: where the input is still every play operator
  is frozen, so no PI of any thresholds or weights moves there, and the parent's residual moves
  there the drift's way both after rising and after falling inputs (``trend_at_rest``; a creep
  follows the move into the rest), or, where every rest is of one kind, steadily: a creep slows
  within each rest, a drift keeps its rate. Beside a creep a drift must show at rest whatever the
  blocks say: on the moves a ramp takes up a creep's slow tail (a log law keeps rising past the
  longest relaxation time); unless with the drift in the creep no longer pays (a creep that came in
  first as the drift's mimic takes the rests' trend). A misfit of the hysteresis form (the PI of the
  rig on another threshold grid, which no refit at the model's thresholds reaches) can make a real
  drift lose a block, but it cannot move at rest. A drift the rests contradict (the residual moving
  the other way after both, or after one of them when both are there: a creep's slow tail follows
  the move into the rest) is refused. A drift the rests show, and that closes ``min_shrink`` of the
  gap at rest (about each rest's own level: there the loop's misfit is a constant), pays without the
  z, gap and BIC rules on the moves: a misfit of the loop 20 times its size hides it there, not at
  rest (its rate is then the rests' own, ``Problem.solve``); at rest it owns a share of the floor
  (below) only beside an effect that moves there (``MOVES_AT_REST``: a creep, a resonance, a delay,
  a low-pass), not beside one that is still with the input (a rate law, an asymmetry, an encoder
  error: maps of a still input or position);
- a creep **does not contradict the rests**: where the input rests a creep relaxes and a misfit
  of the loop (another threshold grid) is a constant, so a creep that makes the residual at rest
  (about each rest's level, fit and select rows) worse by ``CREEP_REST_Z`` standard errors fits the
  moves' misfit, not a creep, and is refused;
- beside another physical effect, it **owns a share of the noise floor**: its own part of the
  select RMS, ``sqrt(mse_without - mse_with)``, is at least ``OWN_SHARE`` (six tenths) of the
  floor's RMS, the weights' refit ``REFIT_SHARE`` (one and a half) floors. The candidates are
  approximations of the physics; what one effect's form leaves near the noise is its misfit, which
  another candidate (the weight refit above all: N free slopes) can always absorb in part. A first
  effect, alone beyond the weights, is held to the other rules only, so a weak single is found;
- it is **worth its parameters**: it improves the BIC on the fit samples, counted with the
  effective number of independent samples of the child's residual (its autocorrelation time: the
  noise left once the effect is in, so slow coloured noise counts for few samples);
- it is **inside its form**: no fitted parameter at the edge of the form (``fit.at_bound``: a
  frequency at the top the sample rate shows, a resonance at its flattest, a second-order bandwidth
  at its most peaked, a rate law at the least contrast between slow and fast moves it may have, an
  asymmetry whose slope falls, rises and falls again). A form pressed against its edge fits the
  shape of a misfit there (a fast pole of the rig, a delay's form, another threshold grid), not the
  effect.

Effects are added greedily while one pays. When the one that closes most of the gap falls short of
the blocks only (real, matters, worth its parameters, owns its share), and closes more than any that
pays, it is tried with each other one as one step too: the blocks it loses may be another effect's
(a resonance beside a drift loses the blocks the drift dominates, and alone a creep would take the
drift's place).
When none pays and the select RMS is still above
``AT_FLOOR`` times the floor, every pair of the rest with at most one nonlinear effect is tried as
one step (two effects that only pay together, one masking the other's fit; two nonlinear ones
searched at once fit one trajectory's select blocks by shape alone: on the real DBO data such a
pair, a 3.4 Hz "resonance" with a rate dependence, made the other recording 10 % worse).
Among those that pay in a round, the one chosen is the
most parsimonious whose select error is within one standard error of the best (the one-standard-
error rule of cross-validation) or whose gap above the floor the best closes less than
``min_shrink`` of (less than an effect must pay to count: the two explain the same thing), ties by
BIC. Last, a backward
elimination: every name in the set (``weights`` too) must still pay against the set without it; the
one that pays least is dropped until all pay and none can go with the rest still at the noise floor
(a weight refit that a physical effect has made unnecessary goes), unless there it pays by
``Z_AT_FLOOR`` standard errors (a weak resonance whose absence leaves the select RMS within
``AT_FLOOR`` of the floor is still the physics when it closes most of that gap).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from hil.diagnose.fit import NONLINEAR, Fit, Problem, at_bound
from hil.diagnose.pays import Z_MIN, gap, gap_closed, mse_drop, rms
from hil.diagnose.roles import Roles
from hil.diagnose.where import AtRest, integrated_time, rests

AT_FLOOR = 1.3  # a select RMS within this factor of the noise floor is "at the noise floor"
# the refits of the whole loop: the weights at the model's thresholds, and on a denser grid
LOOP_REFITS = ("weights", "thresholds")
# beside another physical effect a name must own this share of the noise floor's RMS of the select
# RMS. Near the floor a whole floor is out of reach: an effect that takes a select RMS below 1.41
# times the floor down to it owns less. Six tenths is what takes a residual 17 % above the floor
# down to it (weakly excited resonances beside a drift or an encoder error owned 0.66-0.73 of the
# floor; the delays a fast amplifier pole left beside a resonance, 0.52-0.67, which three quarters
# was set to keep out, are gone since the resonance's form has that pole, ``Dynamics.tau``)
OWN_SHARE = 0.6
# the effects with a time of their own, which move while the input rests (a creep relaxes, a mode or a
# low-pass settles, a delay plays the move out); the others map a still input or position to a
# constant there, so beside them what a drift closes at rest is its own
MOVES_AT_REST = frozenset({"creep", "dynamics", "delay", "bandwidth"})
# ... and the weights' refit this many floors: N free slopes take up most of what a physical form
# leaves near the floor (beside the strongest rate law, whose form is not the material's, the refit
# owned 1.1-1.2 floors and made the other recording worse in two of four cases; a weight error
# owns tens to hundreds of floors)
REFIT_SHARE = 1.5
# a creep that makes the residual at rest worse by this many standard errors is refused: a creep
# relaxes where the input rests, a misfit of the loop is a constant there
CREEP_REST_Z = Z_MIN
# near the floor, where the noise's own standard error is least sure (coloured noise, quantisation),
# a name the rest reaches the floor without stays only if it pays by this many standard errors
Z_AT_FLOOR = 10.0
# the weights' refit from the nominal model must close more of the select gap than it closes on
# each of this many rolls of the nominal's residual in time (``rolled_gap_closed``): a roll keeps
# the residual's colour and cuts its tie to the input. Slow sensor noise three times the white floor
# took a refit of the loop to 35 % of the gap at 78 standard errors (null case of seed 230), where
# one of its rolls reached 39 %; weight errors close 58-77 % where their rolls reach at most 15-37 %
ROLLS = 19


def rolled_gap_closed(
    prob: Problem,
    nominal: Fit,
    roles: Roles,
    floor: float,
    hint: dict,
    names: frozenset = frozenset({"weights"}),
) -> list[float]:
    """The share of the select gap above ``floor`` a refit of the loop (``names``: the weights', or
    the denser grid's of ``thresholds``) closes on the nominal model's output plus its residual
    rolled by each of ``ROLLS`` shifts (a twentieth of the recording to nineteen twentieths): what a
    refit of the loop closes of noise of the residual's own colour, tied to the input by chance
    alone."""
    n = prob.y.size
    r = prob.y - nominal.pred
    sel = roles.select
    if n < 40 or not gap(rms(r[sel]) ** 2, floor) > 0:
        return []
    out = []
    for k in np.linspace(n / 20, n - n / 20, ROLLS).astype(int):
        rolled = Problem(prob.chain, nominal.pred + np.roll(r, int(k)), prob.w0)
        rolled.select, rolled.floor, rolled.min_shrink = sel, prob.floor, prob.min_shrink
        f = rolled.fit(names, roles.fit, {}, hint)
        rr = rolled.y[sel] - nominal.pred[sel]  # the rolled residual on the select rows
        out.append(gap_closed(rms(rr), rms(rolled.y[sel] - f.pred[sel]), floor))
    return out


def trend_at_rest(
    r: np.ndarray,
    t: np.ndarray,
    at_rest: list[tuple[np.ndarray, int]],
    rate: float,
    curve: np.ndarray | None = None,
) -> dict:
    """Does residual ``r`` move at rest as a trend of rate ``rate`` [m/s] would (or, for a curved
    drift, as its ``curve`` [m] over the recording does: ``AtRest.along``, each kind's z its
    coefficient on the curve over its error, the same z as the slope's for a ramp)?

    The slope of ``r`` within each rest (input still: every PI state frozen, whatever its grid)
    pooled over the rests reached from below and, apart, over those reached from above. A drift
    moves both the same way; a creep follows the move into the rest, a hysteresis misfit does not
    move at all. Each slope's standard error comes from the detrended residual at rest, counted with
    its autocorrelation time (slow coloured noise is few samples). ``pays``: both kinds of rest
    present and each slope at least ``Z_MIN`` standard errors in the direction of ``rate``;
    ``against``: both present and each as far the other way (the rests contradict the trend);
    ``split``: both present and one of them moving the other way (a creep's tail, not a trend).
    With rests of one kind only, ``pays`` when the trend is steady there (``steady_one_kind``):
    the slope real over the second half of the rests too, the first half's no faster beyond its
    errors and a quarter of the slope (a creep moves such rests the drift's way too, but slows)."""
    ar = AtRest(t, at_rest) if at_rest else None
    rr = r[ar.rows] if ar is not None else r[:0]
    curved = curve is not None and ar is not None
    if curved:
        assert ar is not None and curve is not None, "curved: both set"
        s = ar.along(rr, curve[ar.rows])
    else:
        s = ar.slopes(rr) if ar is not None else {}
    z: dict[str, float | None] = {}
    for came_from, key in ((1, "z_from_below"), (-1, "z_from_above")):
        if came_from not in s or (rate == 0 and not curved):
            z[key] = None
            continue
        b, se = s[came_from]
        sign = 1.0 if curved else math.copysign(1.0, rate)
        z[key] = sign * b / se if 0 < se < math.inf else 0.0
    seen = [v for v in z.values() if v is not None]
    both = seen if len(seen) == len(z) else []  # the two kinds' z, or none
    pays = bool(both) and min(both) >= Z_MIN
    against = bool(both) and max(both) <= -Z_MIN
    # one moving the other way: the rests follow the move into them (a creep's slow tail, which a
    # ramp takes up on the moves), not a trend
    split = bool(both) and min(both) < 0
    # rests of one kind only: a creep moves them the way of the move into them too, but slows
    # within each rest; a drift keeps its rate. So one kind shows a trend when the slope is real in
    # the second half of the rests as in the whole, and the first half's is not faster by more
    # than its errors and a quarter of the slope
    steady = None
    if len(seen) == 1 and curved:
        # a curved drift's rate is its own, not steady: its form is what the rests test
        steady = bool(seen[0] >= Z_MIN)
        pays = steady
    elif len(seen) == 1 and ar is not None and rate != 0:
        (c,) = s
        sign = math.copysign(1.0, rate)
        (b1, e1), (b2, e2) = ar.halves(rr)[c]
        b = s[c][0]
        late_z = sign * b2 / e2 if e2 > 0 else 0.0
        slowing = sign * (b1 - b2) - 2.0 * math.hypot(e1, e2) - 0.25 * abs(b)
        steady = bool(seen[0] >= Z_MIN and late_z >= Z_MIN and slowing <= 0)
        pays = steady
    return {
        "rests": len(at_rest),
        **z,
        "pays": pays,
        "against": against,
        "split": split,
        **({"steady_one_kind": steady} if steady is not None else {}),
    }


@dataclass
class SearchResult:
    final: Fit  # the chosen set, fitted on the fit samples
    nominal: Fit
    base: Fit  # weights alone
    first_round: list[dict]
    steps: list[dict]
    weights_row: dict | None
    names: frozenset
    eliminated: list[dict]
    tried: list[dict]  # the rows of each round that were not chosen
    n_eff: float  # effective independent samples of the final model's fit residual
    best_first: Fit  # of the first round (weights alone, or weights and one effect): least select RMS


def search(
    prob: Problem,
    roles: Roles,
    candidates: tuple[str, ...],
    *,
    min_shrink: float,
    floor: float,
    hint: dict,
) -> SearchResult:
    y, sel, fitrows = prob.y, roles.select, roles.fit
    # by id, with the fit kept alive beside its figure: a freed fit's id is reused by a new one
    neff_cache: dict[int, tuple[Fit, float]] = {}

    def sel_rms(f: Fit) -> float:
        return rms(y[sel] - f.pred[sel])

    def n_eff(f: Fit) -> float:
        if id(f) not in neff_cache:
            r = y[fitrows] - f.pred[fitrows]
            neff_cache[id(f)] = (f, max(fitrows.size / integrated_time(r), 10.0))
        return neff_cache[id(f)][1]

    def bic(f: Fit, n: float) -> float:
        r = y[fitrows] - f.pred[fitrows]
        s2 = float(r @ r) / r.size + 1e-300
        return n * math.log(s2) + (f.n_params + 1) * math.log(n)

    blocks = [b for b in roles.select_blocks if b.size] or [sel]
    # where the input rests (the PI's states frozen): in the fit recording's fit and select rows, the
    # input still to within what moves the model's steepest branch by the noise floor
    slope = float(np.sum(np.abs(prob.w0))) or 1.0
    still = prob.chain.shift(prob.chain.v)
    at_rest = rests(still, roles.model_rows, floor / slope)
    prob.floor, prob.min_shrink = floor, min_shrink  # what a form's higher order must pay
    # the fit rows' rests, where a drift's rate can be read apart from the loop (``Problem.solve``)
    prob.at_rest = AtRest(prob.chain.t, rests(still, roles.fit, floor / slope))

    model_rests = AtRest(prob.chain.t, at_rest)

    def rms_within_rests(r: np.ndarray) -> float:
        """RMS of ``r`` at rest about each rest's own mean."""
        return rms(model_rests.centred(r[model_rests.rows]))

    def blocks_paying(f: Fit, parent: Fit) -> tuple[int, int]:
        """Select blocks (above the noise floor) where ``f`` beats ``parent``, and their number."""
        seen = [b for b in blocks if rms(y[b] - parent.pred[b]) > 1.5 * floor] or blocks
        return sum(1 for b in seen if rms(y[b] - f.pred[b]) < rms(y[b] - parent.pred[b])), len(seen)

    def row(f: Fit, parent: Fit, name: str) -> dict:
        parts = name.split("+")  # a pair added together: "a+b"
        beside = bool(f.names - set(parts) - {"weights"})  # another physical effect is in already
        rate = f.params("drift")["rate"] if "drift" in parts else None
        # a curved drift (a degree above one): the rests test its own curve
        curve = None
        if "drift" in parts and f.params("drift").get("shape"):
            (dr,) = [e for e in f.effects if e.name == "drift"]
            curve = dr.apply(prob.chain.t, prob.chain.t, np.zeros(prob.chain.t.size))
        moving = bool((f.names - set(parts)) & MOVES_AT_REST)  # ... and one that moves at rest
        stats = row_stats(f, parent, rate, beside, name in LOOP_REFITS, moving, curve)
        rest = stats.get("trend_at_rest")
        if "drift" in parts and "creep" in f.names and not (rest and rest["pays"]) and stats["accepted"]:
            # beside a creep a drift must show at rest: on the moves a ramp takes up a creep's
            # slow tail (a log law keeps rising past the longest relaxation time); unless with it
            # in the creep no longer pays (then the creep was the drift's mimic, and goes in the
            # elimination)
            no_creep = refit(f.names - {"creep"}, f)
            creep_pays = row_stats(f, no_creep, None, bool(no_creep.names - {"weights"}))["accepted"]
            if creep_pays:
                stats = dict(stats, accepted=False, beside_creep_not_at_rest=True)
        if "creep" in parts and model_rests.rows.size:
            # a creep relaxes where the input rests; a misfit of the loop (another threshold grid)
            # is a constant there. A creep that makes the rests worse fits the moves' misfit
            rest_p = model_rests.centred((y - parent.pred)[model_rests.rows])
            rest_c = model_rests.centred((y - f.pred)[model_rests.rows])
            drop, se = mse_drop(rest_p, rest_c, floor)
            at = {"rms_before": rms(rest_p), "rms_after": rms(rest_c), "z": drop / se if se > 0 else 0.0}
            stats = dict(stats, creep_at_rest=at)
            if at["z"] <= -CREEP_REST_Z:
                stats = dict(stats, accepted=False, creep_against_rests=True)
        # the asymmetry's gains are linear, solved with the weights: read from the fitted effect
        th = f.theta | ({"asymmetry": f.params("asymmetry")} if "asymmetry" in parts else {})
        edge = {p: k for p in parts if (k := at_bound(p, th, prob.chain.dt, prob.chain.rates))}
        if edge:  # the form at its edge fits a misfit's shape, not the effect (``at_bound``)
            stats = dict(stats, at_bound=edge, accepted=False)
        if len(parts) == 2:
            return {"effect": name, "params": {p: f.params(p) for p in parts}, **stats}
        return {"effect": name, "params": f.params(name), **stats}

    def row_stats(
        f: Fit,
        parent: Fit,
        rate: float | None,
        beside: bool,
        refit: bool = False,
        moving: bool = True,
        curve: np.ndarray | None = None,
    ) -> dict:
        before, after = sel_rms(parent), sel_rms(f)
        shrink = 1.0 - after / before if before > 0 else 0.0
        closed = gap_closed(before, after, floor)
        drop, se = mse_drop(y[sel] - parent.pred[sel], y[sel] - f.pred[sel], floor)
        z = drop / se if se > 0 else (math.inf if drop > 0 else 0.0)
        n = n_eff(f)  # the noise left once the effect is in
        d_bic = bic(f, n) - bic(parent, n)
        paying, seen = blocks_paying(f, parent)
        # a trend must show everywhere (in every select block, or where the input rests, the same
        # way after rising and falling inputs); the weights' own refit in half of them (a model whose
        # threshold grid cannot follow the loop trades error between parts of it when refitted: a
        # re-identification of the whole loop, not a shape fitted to some blocks); any other effect
        # in three of every four
        trend = rate is not None
        need = seen if trend else math.ceil((0.5 if refit else 0.75) * seen)
        rest = (
            trend_at_rest(y - parent.pred, prob.chain.t, at_rest, rate, curve) if rate is not None else None
        )
        shown_at_rest = False
        if rest is not None and at_rest:
            # at rest the loop's misfit is a constant per rest: what a trend closes of the gap there
            # is its own, however large the misfit that hides it on the moves
            rb, ra = rms_within_rests(y - parent.pred), rms_within_rests(y - f.pred)
            rest["gap_closed"] = gap_closed(rb, ra, floor)
            # the moves may lose some of their gap to it (the weights refitted beside it trade the
            # loop's misfit between blocks: 2 % on the cases the rule was made for), but not a larger
            # share than it closes at rest: slow sensor noise that moved three rests alike gave a
            # "drift" that opened the select gap seven times over (null case of seed 196)
            rest["moves_pay_for_it"] = bool(closed < -rest["gap_closed"])
            shown_at_rest = rest["pays"] and rest["gap_closed"] >= min_shrink and not rest["moves_pay_for_it"]
            rest["rate_read_at_rest"] = f.drift_at_rest
            rest["own_rms"] = math.sqrt(max(rb * rb - ra * ra, 0.0))
        own = math.sqrt(max(before * before - after * after, 0.0))  # its own part of the RMS
        own_min = (REFIT_SHARE if refit else OWN_SHARE) * floor  # what it must own beside another effect
        owns = own >= own_min or not beside
        # real, matters, worth its parameters and its own, but not in enough blocks: another effect
        # the blocks it loses show may mask it (``masked`` in the search)
        everywhere = paying >= need or (rest is not None and rest["pays"])
        short_of_blocks = z >= Z_MIN and closed >= min_shrink and d_bic < 0 and owns and not everywhere
        return {
            "rms_before": before,
            "rms_after": after,
            "shrink": shrink,
            "gap_closed": closed,
            "z": min(z, 1e6),
            "delta_bic": d_bic,
            "n_params": f.n_params - parent.n_params,
            "select_blocks_paying": f"{paying}/{seen}",
            "own_rms": own,
            "short_of_blocks": short_of_blocks,
            **({"trend_at_rest": rest} if rest else {}),
            "accepted": bool(
                (
                    (z >= Z_MIN and closed >= min_shrink and d_bic < 0 and everywhere and owns)
                    or (shown_at_rest and rest is not None and (rest["own_rms"] >= own_min or not moving))
                )
                and not (rest is not None and (rest["against"] or rest["split"]))
            ),
        }

    def refit(names: frozenset, like: Fit) -> Fit:
        return prob.fit(names, fitrows, like.theta, hint)

    nominal = prob.finish(Fit(frozenset(), prob.w0, [], 0.0, {}, 0), fitrows)
    effects = [c for c in candidates if c != "weights"]
    base = prob.fit(frozenset({"weights"}), fitrows, {}, hint)
    first_round = [dict(row(base, nominal, "weights"), of="nominal")]
    if "weights" in candidates:
        w_row = first_round[0]
        rolled = rolled_gap_closed(prob, nominal, roles, floor, hint)
        w_row["rolled_gap_closed_max"] = max(rolled) if rolled else None
        if rolled and w_row["accepted"] and not float(w_row["gap_closed"]) > max(rolled):
            w_row.update(accepted=False, not_beyond_its_rolls=True)
    fits: dict[str, Fit] = {}
    for name in effects:
        try:
            f = prob.fit(frozenset({"weights", name}), fitrows, {}, hint)
        except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
            first_round.append({"effect": name, "error": str(exc)})
            continue
        fits[name] = f
        r = row(f, base, name)
        r["of"] = "weights"
        r["shrink_vs_nominal"] = 1.0 - sel_rms(f) / sel_rms(nominal) if sel_rms(nominal) > 0 else 0.0
        if name == "thresholds" and r["accepted"]:
            # a refit of the loop on a denser grid, held to the weights' rolls rule (slow noise)
            rolled = rolled_gap_closed(prob, nominal, roles, floor, hint, f.names)
            closed = gap_closed(sel_rms(nominal), sel_rms(f), floor)
            r["rolled_gap_closed_max"] = max(rolled) if rolled else None
            if rolled and not closed > max(rolled):
                r.update(accepted=False, not_beyond_its_rolls=True)
                fits.pop(name)  # out of the search: what it closes, a refit closes of noise
        first_round.append(r)

    def choose(paying: list[tuple[dict, Fit]]) -> tuple[dict, Fit]:
        """The most parsimonious of those within one standard error of the best select error, or
        whose gap above the floor the best closes less than ``min_shrink`` of (less than an effect
        must pay: they explain the same)."""
        best_r, best_f = min(paying, key=lambda x: x[0]["rms_after"])
        g_best = gap(best_r["rms_after"] ** 2, floor)
        near = []
        for r, f in paying:
            drop, se = mse_drop(y[sel] - f.pred[sel], y[sel] - best_f.pred[sel], floor)
            g = gap(r["rms_after"] ** 2, floor)
            if f is best_f or drop <= se or g_best >= (1 - min_shrink) * g:
                near.append((f.n_params, bic(f, n_eff(f)), r, f))
        near.sort(key=lambda x: (x[0], x[1]))
        # the others that explain the select data as well (the ``near`` above): this recording
        # cannot tell them from the one taken (a delay under a sample and a low-pass)
        as_well = [r["effect"] for _, _, r, _ in near[1:]]
        return dict(near[0][2], as_well=as_well), near[0][3]

    def pairs(parent: Fit, among: list[tuple[str, str]]) -> list[tuple[dict, Fit]]:
        """Each pair ``a+b`` of ``among`` added to ``parent`` as one step, fitted afresh."""
        out = []
        for a, b in among:
            if a in NONLINEAR and b in NONLINEAR:
                continue  # two nonlinear searches at once: the least identifiable step, not taken
            try:
                f = prob.fit(parent.names | {a, b}, fitrows, parent.theta, hint)
            except (ValueError, np.linalg.LinAlgError, FloatingPointError):
                continue
            out.append((row(f, parent, f"{a}+{b}"), f))
        return out

    current = base
    steps: list[dict] = []
    tried: list[dict] = []  # every other row of each round
    pool = dict(fits)
    while pool:
        rows = []
        for name, f in pool.items():
            if current is not base:
                try:
                    f = prob.fit(current.names | {name}, fitrows, current.theta, hint, start=fits[name].theta)
                except (ValueError, np.linalg.LinAlgError, FloatingPointError):
                    continue
                pool[name] = f
            rows.append((row(f, current, name), f))
        paying = [(r, f) for r, f in rows if r["accepted"]]

        short = [(r, f) for r, f in rows if r["short_of_blocks"]]
        if paying and short and len(pool) > 1:
            # the one that closes most but falls short of the blocks, when it closes more than any
            # that pays: the blocks it loses may be another effect's, which masks it (a drift beside
            # a resonance). Then it is tried with each other one, and those pairs compete too
            masked = min(short, key=lambda x: x[0]["rms_after"])[0]["effect"]
            if sel_rms(pool[masked]) < min(r["rms_after"] for r, _ in paying):
                others = [o for o in sorted(pool) if o != masked]
                extra = pairs(current, [(min(masked, o), max(masked, o)) for o in others])
                rows += extra
                paying += [(r, f) for r, f in extra if r["accepted"]]
        if not paying and len(pool) > 1 and sel_rms(current) > AT_FLOOR * floor:
            # no one effect pays but much is left: two that only pay together (one masks the
            # other's fit, e.g. a drift under a resonance), the nonlinear one searched afresh
            tried.extend(dict(r, round=len(steps) + 1) for r, _ in rows)
            rows = pairs(current, list(itertools.combinations(sorted(pool), 2)))
            paying = [(r, f) for r, f in rows if r["accepted"]]
        if not paying:
            tried.extend(dict(r, round=len(steps) + 1) for r, _ in rows)
            break
        r, f = choose(paying)
        tried.extend(dict(x, round=len(steps) + 1) for x, _ in rows if x["effect"] != r["effect"])
        steps.append(dict(r, round=len(steps) + 1, chosen=True))
        current = f
        for name in r["effect"].split("+"):
            pool.pop(name)

    # backward elimination: every name must still pay against the set without it
    weights_row: dict | None = None
    eliminated: list[dict] = []
    if current is base:
        weights_row = first_round[0]
        if not weights_row["accepted"]:
            current = nominal
    while current.names:
        tests = []
        for name in sorted(current.names):
            if current.names == {"weights"}:
                tests.append((first_round[0], nominal))
                break
            without = refit(current.names - {name}, current)
            tests.append((row(current, without, name), without))
        for r, _ in tests:
            if r["effect"] == "weights":
                weights_row = r
        # a name the rest reaches the noise floor without is not needed either, unless it pays
        # there far beyond what the noise could do (a weak resonance alone above a floor it
        # closes 70 % of the gap to, at 25 standard errors, is the physics; a ride-along is not)
        failing = [
            (r, w)
            for r, w in tests
            if not r["accepted"] or (sel_rms(w) <= AT_FLOOR * floor and float(r["z"]) < Z_AT_FLOOR)
        ]
        if not failing:
            break
        r, without = min(failing, key=lambda x: x[0]["z"])
        why = "no longer pays beyond the rest" if not r["accepted"] else "the rest is at the noise floor"
        eliminated.append(dict(r, step=f"dropped: {why}"))
        current = without
    return SearchResult(
        current,
        nominal,
        base,
        first_round,
        steps,
        weights_row,
        current.names,
        eliminated,
        tried,
        n_eff(current),
        min([base, *fits.values()], key=sel_rms),
    )

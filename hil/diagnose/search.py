"""The search over candidate sets, judged on the select samples only.

Every candidate is a re-identification: the PI weights and the effect fitted jointly (``fit.py``).
``weights`` alone is the base every effect must beat: an effect is accepted only when, added to the
set already in, it lowers the RMS on the select samples by ``min_shrink`` or more (and in at least
three of every four select blocks) *and* improves the Bayesian information criterion on the fit
samples (counted with the effective number of independent samples of the autocorrelated residual).
Effects are added greedily while one pays. Whether the weights themselves needed a refit is then
asked the same way (the final set with the nominal weights against it with refitted ones).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.diagnose.fit import Fit, Problem
from hil.diagnose.roles import Roles

AT_FLOOR = 1.3  # a select RMS within this factor of the noise floor is "at the noise floor"


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else 0.0


@dataclass
class SearchResult:
    final: Fit  # the chosen set, fitted on the fit samples
    nominal: Fit
    base: Fit  # weights alone
    first_round: list[dict]
    steps: list[dict]
    weights_row: dict | None
    names: frozenset


def search(
    prob: Problem,
    roles: Roles,
    candidates: tuple[str, ...],
    *,
    min_shrink: float,
    n_eff: float,
    floor: float,
    hint: dict,
) -> SearchResult:
    y, sel, fitrows = prob.y, roles.select, roles.fit

    def sel_rms(f: Fit) -> float:
        return rms(y[sel] - f.pred[sel])

    def bic(f: Fit) -> float:
        r = y[fitrows] - f.pred[fitrows]
        s2 = float(r @ r) / r.size + 1e-300
        return n_eff * math.log(s2) + (f.n_params + 1) * math.log(n_eff)

    cut = np.flatnonzero(np.diff(sel) > 1)
    blocks = np.split(sel, cut + 1)

    def blocks_paying(f: Fit, parent: Fit) -> tuple[int, int]:
        """Select blocks (above the noise floor) where ``f`` beats ``parent``, and their number."""
        seen = [b for b in blocks if rms(y[b] - parent.pred[b]) > 1.5 * floor] or blocks
        return sum(1 for b in seen if rms(y[b] - f.pred[b]) < rms(y[b] - parent.pred[b])), len(seen)

    def row(f: Fit, parent: Fit, name: str) -> dict:
        before, after = sel_rms(parent), sel_rms(f)
        shrink = 1.0 - after / before if before > 0 else 0.0
        d_bic = bic(f) - bic(parent)
        paying, seen = blocks_paying(f, parent)
        # a trend must show everywhere; any other effect in three of every four blocks
        need = seen if name == "drift" else math.ceil(0.75 * seen)
        return {
            "effect": name,
            "params": f.params(name),
            "rms_before": before,
            "rms_after": after,
            "shrink": shrink,
            "delta_bic": d_bic,
            "n_params": f.n_params - parent.n_params,
            "select_blocks_paying": f"{paying}/{seen}",
            "accepted": bool(shrink >= min_shrink and d_bic < 0 and paying >= need),
        }

    nominal = prob.finish(Fit(frozenset(), prob.w0, [], 0.0, {}, 0), fitrows)
    effects = [c for c in candidates if c != "weights"]
    base = prob.fit(frozenset({"weights"}), fitrows, {}, hint)
    first_round = [dict(row(base, nominal, "weights"), of="nominal")]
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
        first_round.append(r)
    current, steps = base, []
    pool = dict(fits)
    while pool and sel_rms(current) > AT_FLOOR * floor:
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
        if not paying:
            break
        r, f = min(paying, key=lambda x: x[0]["rms_after"])
        steps.append(r)
        current = f
        pool.pop(r["effect"])
    names = current.names
    weights_row = None
    if names != {"weights"} or steps:
        fixed = prob.fit(names - {"weights"}, fitrows, current.theta, hint)
        weights_row = row(current, fixed, "weights")
        if not weights_row["accepted"]:
            current, names = fixed, fixed.names
    else:
        weights_row = first_round[0]
        if not weights_row["accepted"]:
            current, names = nominal, frozenset()
    return SearchResult(current, nominal, base, first_round, steps, weights_row, names)

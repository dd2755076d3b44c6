#!/usr/bin/env python
"""Benchmark v2 of the sim-to-real diagnosis: blind, on held-out recordings of other trajectories.

Recordings come from the truth rig (``firmware_sim.truth_rig``: independent code, every effect in
another form than its candidate). Each case is a fit recording and a validation recording of the
*same rig* driven along a *different trajectory*; the diagnosis fits and chooses on the first and
reports on the second (``diagnose(rec, model, validate)``, as ``hil diagnose --validate``). Cases:
every effect alone at magnitudes from about the noise floor to strong, pairs, and null cases (white
noise, coloured noise, a small weight error). Scoring: a single is right when its effect is the
verdict; a pair when both are found; a spurious effect is any accepted effect not hidden
("weights" counts as spurious only where no weight error and no creep was hidden: a creep with
zero static gain is a weight error at low rates); precision and recall per effect; shrink on the
report recording only. The truth rig's weight error is another PI grid, so ``thresholds`` (the
denser grid refitted) names it too, wherever ``weights`` would (``single_accuracy_weights_strict``:
the singles with a weight error right only as ``weights``). ``worse_without_transfers_false``: cases
with a report shrink below zero whose result does not say ``transfers: false``. Printed: the
confusion matrix, and with ``--json`` everything as JSON.

Goals (issue 9): singles right >= 95 %, pairs both found >= 90 %, a spurious effect in <= 5 % of
cases, no effect on any null case, median report shrink >= 80 %, a 40 s recording at 1 kHz
diagnosed in <= 30 s.

Seeds: a seed draws the rig (its PI grid, weights, effect parameters) and both trajectories. The
method's rules were shaped looking at some of them (``DESIGN_SEEDS``); a figure on those is not
held out. ``--first-seed N`` shifts every seed by N (singles, pairs and null cases): the JSON says
which seeds ran (``seeds``) and whether any of them shaped the method (``untouched``). Report the
goals on an untouched run; once a rule is changed looking at a run, its seeds join
``DESIGN_SEEDS``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from firmware_sim.truth_rig import TRUTH_EFFECTS, truth_record
from hil.diagnose import diagnose
from hil.model import load_model
from hil.recording import Recording

PAIRS = [
    ("creep", "delay"),
    ("weights", "drift"),
    ("dynamics", "encoder_error"),
    ("asymmetry", "creep"),
    ("dynamics", "drift"),
    ("rate_dependence", "delay"),
]
NULLS = [("white", {}), ("coloured", {"coloured": 3e-9}), ("weight error", {"weight_error": 1})]
# the seeds the method's rules were shaped on (issue 9's sessions). Singles 2 ran once to test a
# rule (exempting fixed-form effects from the own-RMS rule) that changed nothing and was not
# adopted. Seeds 4-7 and 8-11 (singles 4-5 and 8-9, pairs, nulls 104-106 and 108-110) were each an
# untouched run until a rule was shaped on its failures (the rate-law contrast and the weights'
# half of the blocks on 4-7, the near-floor rule on 8-11). The amplifier's low-pass (2026-12-18)
# was shaped looking at the bandwidth singles of seeds 0, 1, 20 and 21. Seeds 28-31 (singles 28-29,
# pairs, nulls 128-130) were an untouched run until three rules were shaped on its failures
# (2026-12-19: a drift the rests show pays alone, a creep's split tail is no drift, a resonance has
# a peak). Seeds 32-35 (singles 32-33, pairs, nulls 132-134) were an untouched run until the share
# of the floor an effect must own beside another (``OWN_SHARE``) was shaped on seed 33's resonance
# beside a drift (2026-12-22). Seeds 36-39 and 40-43 ran untouched with it; then three rules were
# shaped on their failures (2026-12-22, second session: the weights' refit owns one and a half
# floors, a form at its edge is refused, a masked resonance is tried with each other effect), so
# they are design seeds too. Seeds 44-47 ran untouched with them; then a drift at rests of one kind
# (steady within them, where a creep slows) was shaped looking at weights + drift of seeds 36-39, 43
# and 46, so 44-47 are design seeds too. Seeds 48-51 ran untouched with it; then beside a creep a
# drift must show at rest (shaped on the log-law creep of seed 48), so 48-51 are design seeds too;
# the next untouched run is ``--first-seed 52``. Seeds 52-55 ran untouched with it; then the
# resonance's form took a fast pole (``Dynamics``' ``tau``: a delay came in beside the resonance of
# seed 53), so 52-55 are design seeds too. Seeds 56-59 ran untouched with it; then a drift shown at
# rest owns a share of the floor there only beside an effect that moves at rest (shaped on weights
# + drift of seed 56), so 56-59 are design seeds too. Seeds 60-63 ran untouched with it; then a drift
# beside a creep need not show at rest when with it in the creep no longer pays (shaped on dynamics
# + drift of seed 63), so 60-63 are design seeds too. Seeds 64-67 and 68-71 ran untouched with it;
# then a rate law at the edge of its contrast is refused (shaped on the weight errors of seeds 56 and
# 68), so 64-71 are design seeds too. Seeds 72-75 ran untouched with it; then the share of the floor
# an effect owns beside another went to six tenths (shaped on the resonances beside a drift or an
# encoder error of seeds 73 and 74), so 72-75 are design seeds too. Seeds 76-79 ran untouched with
# it; then a creep that makes the rests worse is refused (shaped on the weight errors of seed 76),
# so 76-79 are design seeds too. Seeds 80-83 and 84-87 ran untouched with it; then an asymmetry whose
# slope zigzags is at the edge of its form (shaped on the weight-error null case of seed 185), so
# 84-87 are design seeds too. Seeds 88-91 and 92-95 ran untouched with it. Seeds 96-99 ran untouched
# with it (2026-12-22); then a drift the rests show may not cost the moves a larger share of their
# gap than it closes at rest (shaped on the coloured-noise null case of seed 196), so 96-99 are
# design seeds too. Seeds 100-103 ran untouched with it; then the resonance was prewarped at its
# f_n (an outside tester's finding, not shaped on any seed): 88-95 and 100-103 ran again with it,
# and 104-107 untouched. Seeds 108-111 and 112-115 ran untouched with it; then the start state was
# judged with the first round's best effect beside it (shaped on a staircase recorded over
# udp_multicast, not on any seed), which changed no virgin case of 88-95 and 100-115; the next
# untouched run is ``--first-seed 116``. Select blocks in pieces (``--select-pieces 4``) were studied
# on 88-91, 100-103 and 108-111 and not adopted (``PIECES_STUDIED``: with pieces they are not
# untouched); a layout or rule shaped from that study makes them design seeds. On 2026-12-24 two
# pieces per block (100-103) and two rules (a share of the floor of one half, and the elimination's
# BIC counted with the noise of the search's end; 108-111) were tried and not adopted, and the
# missed resonances of pairs of seeds 88, 102, 108, 110, 111 and 115 were probed. Then (2026-12-24,
# second session) a contiguous select block that sees far more or far less than its share of the
# input's fast changes was moved onto its share (``hil.diagnose.roles.balanced_starts``), shaped from
# those probes and tried on 108-111: pairs 88, 102, 108-111 and 115, singles 108-109 and nulls
# 208-210 are design seeds. Seeds 116-131 ran untouched with it (four runs, pre-committed); then the
# weights' refit from the nominal must beat its refit on rolls of the residual (``ROLLS``; shaped on
# the coloured-noise null case of seed 230), so 128-131 are design seeds too. Seeds 132-147 ran
# untouched with it (four runs, pre-committed: every goal met). Seeds 148-151 ran untouched
# (2026-12-25) with the creep's drive chosen by the data (the voltage or the position; shaped on
# the physics truth's design run 300, not on any seed here): every goal met (singles 98.1 %, pairs
# 100 %, spurious 1.1 %, median report shrink 0.877). Seeds 152-155 ran untouched (2026-12-25)
# with a chosen asymmetry refitted on finer dead zones (its selection unchanged; shaped on the
# physics truth's design run 300 and bench_compensation's asymmetry rig): singles 100 %, pairs
# 83.3 %, spurious 1.1 %, nulls clean, median report shrink 0.898. Seeds 156-159 ran untouched
# (2026-12-25) with a BIC of whitened residuals and stepwise selection (shaped on
# bench_compensation's rig with every effect together and the physics truth's design run 300): a
# coloured-noise null case took a drift, pairs 87.5 %, spurious 5.7 %; it was not adopted, and as
# these seeds chose between the two methods they are design seeds; the next untouched run is
# ``--first-seed 160``
DESIGN_SEEDS = {
    # singles: two seeds of each of these runs
    "single": {
        s + k
        for s in (0, 4, 8, 20, 28, 32, 36, 40, 44, 48, 52, 56, 60, 64, 68, 72, 76, 84, 96, 108, 128, 156)
        for k in (0, 1)
    },
    "pair": {
        *range(12),
        *range(28, 80),
        *range(84, 89),
        *range(96, 100),
        102,
        *range(108, 112),
        115,
        *range(128, 132),
        *range(156, 160),
    },
    "null": {
        100,
        101,
        102,
        *range(104, 107),
        *range(108, 111),
        *range(128, 131),
        *range(132, 135),
        *range(136, 139),
        *range(140, 143),
        *range(144, 147),
        *range(148, 151),
        *range(152, 155),
        *range(156, 159),
        *range(160, 163),
        *range(164, 167),
        *range(168, 171),
        *range(172, 175),
        *range(176, 179),
        *range(184, 187),
        *range(196, 199),
        *range(208, 211),
        *range(228, 231),
        *range(256, 259),
    },
}


# the seeds the select layout in pieces was studied on (2026-12-22; singles and pairs)
PIECES_STUDIED = {*range(88, 92), *range(100, 104), *range(108, 112)}


def cases(magnitudes, seeds, null_seeds, pair_seeds=None):
    for eff in TRUTH_EFFECTS:
        for m in magnitudes:
            for s in seeds:
                yield "single", {eff: m}, s, {}
    for a, b in PAIRS:
        for s in seeds if pair_seeds is None else pair_seeds:
            yield "pair", {a: 0.7, b: 0.7}, s, {}
    for name, opts in NULLS:
        for s in null_seeds:
            yield f"null: {name}", {}, s, opts


def _rec(model, effects, seed, traj, duration, opts, before=0.0):
    eff = dict(effects)
    if opts.get("weight_error"):
        # a 0.3 % bend of the weights; but the truth rig's weights form always runs its own PI (twice
        # the operators, at other thresholds), which no refit at the model's thresholds reaches:
        # 100-200 nm are left after the refit (3.6 % of the stroke before it)
        eff["weights"] = 0.05
    t, u, y = truth_record(
        model,
        eff,
        duration=duration,
        seed=seed,
        traj_seed=traj,
        coloured=opts.get("coloured", 0.0),
        before=before,
    )
    return Recording({"t": t, "u": u, "y": y}, {}, "truth rig")


def run_case(args):
    kind, effects, seed, opts, duration, before, pieces = args
    model = load_model()
    fit = _rec(model, effects, seed, seed, duration, opts, before)
    val = _rec(model, effects, seed, seed + 500, duration, opts, before)
    t0 = time.process_time()
    d = diagnose(fit, model, val, select_pieces=pieces)
    hf = d.how_far
    return {
        "kind": kind,
        "hidden": effects,
        "seed": seed,
        "verdict": d.verdict,
        "effects": d.effects,
        "transfers": d.transfers,
        "shrink": hf["shrink"],
        "rms_before": hf["rms_before"],
        "rms_after": hf["rms_after"],
        "noise_floor": hf["noise_floor"],
        "start_state_estimated": [k for k, v in d.start_state.items() if not v["virgin"]],
        "cpu_s": time.process_time() - t0,
    }


# the truth rig's weight error is another PI model (twice the operators at other thresholds): the
# ``thresholds`` candidate (a denser grid refitted) names it as well as the weights' refit does
LOOP = {"weights", "thresholds"}


def _named(effect: str, effects: list[str]) -> bool:
    """Is the hidden ``effect`` among the accepted ``effects`` (a weight error also as ``thresholds``)?"""
    return effect in effects or (effect == "weights" and bool(LOOP & set(effects)))


def _spurious(row) -> list[str]:
    hidden = set(row["hidden"])
    allowed = hidden | (LOOP if hidden & {"weights", "creep"} else set())
    return [e for e in row["effects"] if e not in allowed]


def main() -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=12.0, help="length of each recording [s]")
    ap.add_argument("--magnitudes", default="0.15,0.4,1.0")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--null-seeds", type=int, default=3)
    # seeds 2 and 3 were added after the drift-at-rest rule was designed on seeds 0 and 1: the
    # pairs' figure is then not only of the cases that shaped the method
    ap.add_argument("--pair-seeds", type=int, default=4)
    ap.add_argument("--first-seed", type=int, default=0, help="shift every seed by this (untouched runs)")
    ap.add_argument(
        "--before",
        type=float,
        default=0.0,
        help="seconds of an earlier run (then a rest at 0 V) before every recording: each starts in the "
        "remanent state that run left, not the virgin one",
    )
    ap.add_argument(
        "--select-pieces",
        type=int,
        default=1,
        help="each select block as this many short pieces spread over the recording (1: contiguous "
        "blocks, the layout the rules were shaped on; README, 'The select layout')",
    )
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    mags = [float(x) for x in a.magnitudes.split(",")]
    if a.first_seed < 0:
        ap.error(f"--first-seed must be >= 0, not {a.first_seed}")
    if not a.before >= 0:
        ap.error(f"--before must be >= 0 s, not {a.before}")
    if a.select_pieces < 1:
        ap.error(f"--select-pieces must be >= 1, not {a.select_pieces}")
    f0 = a.first_seed
    seeds = {
        "single": list(range(f0, f0 + a.seeds)),
        "pair": list(range(f0, f0 + a.pair_seeds)),
        "null": [100 + s for s in range(f0, f0 + a.null_seeds)],
    }
    grid = cases(mags, seeds["single"], seeds["null"], seeds["pair"])
    todo = [(*c, a.duration, a.before, a.select_pieces) for c in grid]
    t_all = time.perf_counter()
    with ProcessPoolExecutor(a.workers) as ex:
        rows = list(ex.map(run_case, todo))
    elapsed = time.perf_counter() - t_all
    labels = list(TRUTH_EFFECTS)
    verdicts = [*labels, "thresholds", "none", "unexplained"]
    confusion = {t: dict.fromkeys(verdicts, 0) for t in [*labels, "none"]}
    singles = [r for r in rows if r["kind"] == "single"]
    pairs = [r for r in rows if r["kind"] == "pair"]
    nulls = [r for r in rows if r["kind"].startswith("null")]
    for r in singles:
        (truth,) = r["hidden"]
        confusion[truth][r["verdict"]] += 1
        r["correct"] = _named(truth, [r["verdict"]])
    for r in pairs:
        r["correct"] = all(_named(e, r["effects"]) for e in r["hidden"])
    for r in nulls:
        confusion["none"][r["verdict"]] += 1
        r["correct"] = not [e for e in r["effects"] if e not in LOOP or r["kind"] != "null: weight error"]
    for r in rows:
        r["spurious"] = (
            _spurious(r)
            if not r["kind"].startswith("null")
            else [e for e in r["effects"] if not (e in LOOP and r["kind"] == "null: weight error")]
        )
    per_effect = {}
    for e in labels:
        tp = sum(1 for r in rows if e in r["hidden"] and _named(e, r["effects"]))
        fn = sum(1 for r in rows if e in r["hidden"] and not _named(e, r["effects"]))
        fp = sum(1 for r in rows if e in r["spurious"])
        per_effect[e] = {
            "precision": tp / (tp + fp) if tp + fp else None,
            "recall": tp / (tp + fn) if tp + fn else None,
        }
    shrinks = [r["shrink"] for r in singles + pairs]
    # speed: a 40 s recording at 1 kHz, validated on another 40 s trajectory
    model = load_model()
    fit = _rec(model, {"creep": 0.6, "delay": 0.6}, 5, 5, 40.0, {})
    val = _rec(model, {"creep": 0.6, "delay": 0.6}, 5, 505, 40.0, {})
    t0 = time.perf_counter()
    diagnose(fit, model, val, select_pieces=a.select_pieces)
    t40 = time.perf_counter() - t0
    n_spurious = sum(1 for r in rows if r["spurious"])
    out = {
        "cases": len(rows),
        "seeds": seeds,
        "before_s": a.before,
        "select_pieces": a.select_pieces,
        # cases where a recording's start state was estimated (not virgin): each recording of the
        # truth rig starts virgin unless --before
        "start_state_estimated": sum(1 for r in rows if r["start_state_estimated"]),
        "untouched": not any(set(seeds[k]) & DESIGN_SEEDS[k] for k in seeds)
        and not (a.select_pieces != 1 and set(seeds["single"] + seeds["pair"]) & PIECES_STUDIED),
        "single_accuracy": float(np.mean([r["correct"] for r in singles])),
        # a weight error right only as ``weights`` (the scoring before the ``thresholds`` candidate)
        "single_accuracy_weights_strict": float(
            np.mean(
                [r["verdict"] == "weights" if "weights" in r["hidden"] else r["correct"] for r in singles]
            )
        ),
        # a report shrink below zero with ``transfers`` not false: the user not told
        "worse_without_transfers_false": sum(
            1 for r in rows if r["shrink"] < 0 and r["transfers"] is not False
        ),
        "pair_both_found": float(np.mean([r["correct"] for r in pairs])) if pairs else None,
        "spurious_case_rate": n_spurious / len(rows),
        "null_cases_with_an_effect": sum(1 for r in nulls if not r["correct"]),
        "null_cases": len(nulls),
        "median_report_shrink": float(np.median(shrinks)),
        "per_effect": per_effect,
        "confusion": confusion,
        "diagnose_40s_1kHz_s": t40,
        "mean_case_cpu_s": float(np.mean([r["cpu_s"] for r in rows])),
        "elapsed_s": elapsed,
        "rows": rows,
    }
    out["goals"] = {
        "singles>=0.95": out["single_accuracy"] >= 0.95,
        "pairs>=0.90": (out["pair_both_found"] or 0) >= 0.90,
        "spurious<=0.05": out["spurious_case_rate"] <= 0.05,
        "no_effect_on_null": out["null_cases_with_an_effect"] == 0,
        "median_shrink>=0.8": out["median_report_shrink"] >= 0.8,
        "40s_recording<=30s": t40 <= 30,
    }
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        print(
            f"{len(rows)} cases: singles {out['single_accuracy']:.1%}, pairs both found "
            f"{out['pair_both_found']:.1%}, spurious effect in {out['spurious_case_rate']:.1%} of cases, "
            f"null cases with an effect {out['null_cases_with_an_effect']}/{len(nulls)}, median report "
            f"shrink {out['median_report_shrink']:.1%}, 40 s recording in {t40:.1f} s"
        )
    print("confusion (rows: hidden, columns: verdict)", file=__import__("sys").stderr)
    w = 8
    lines = [" " * 16 + " ".join(f"{v[:w]:>{w}s}" for v in verdicts)]
    for tr in confusion:
        lines.append(f"{tr:16s}" + " ".join(f"{confusion[tr][v]:{w}d}" for v in verdicts))
    for r in rows:
        if not r["correct"] or r["spurious"]:
            lines.append(f"  {r['kind']}: {r['hidden']} seed {r['seed']} -> {r['verdict']} {r['effects']}")
    print("\n".join(lines), file=__import__("sys").stderr)
    return out


if __name__ == "__main__":
    main()

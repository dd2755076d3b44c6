#!/usr/bin/env python
"""Blind proof of the sim-to-real diagnosis on withheld effects, and its speed.

Recordings come from the truth rig (``firmware_sim.truth_rig``: independent implementations and
other model forms than the diagnosis candidates) with one hidden effect at a time (several
magnitudes and seeds), pairs of effects, and null cases with none. Each is diagnosed blind against
the nominal model; printed: the confusion matrix, the attribution accuracy, the false-alarm rate on
the null cases, the median held-out shrink, and the time to diagnose a 40 s recording at 1 kHz.

Goals (issue 6): at least 90 % correct attribution, no false alarm on null cases, median held-out
shrink at least 70 %, a 40 s recording at 1 kHz within 60 s.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from firmware_sim.truth_rig import TRUTH_EFFECTS, truth_record
from hil.diagnose import diagnose
from hil.model import load_model
from hil.recording import Recording

PAIRS = [("creep", "delay"), ("weights", "drift"), ("dynamics", "encoder_error"), ("asymmetry", "creep")]


def cases(magnitudes, seeds, null_seeds):
    for eff in TRUTH_EFFECTS:
        for m in magnitudes:
            for s in seeds:
                yield "single", {eff: m}, s
    for a, b in PAIRS:
        for s in seeds:
            yield "pair", {a: 0.7, b: 0.7}, s
    for s in null_seeds:
        yield "null", {}, 100 + s


def main() -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=20.0, help="length of each recording [s]")
    ap.add_argument("--magnitudes", default="0.3,0.6,1.0")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--null-seeds", type=int, default=8)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    model = load_model()
    mags = [float(x) for x in a.magnitudes.split(",")]
    labels = [*TRUTH_EFFECTS, "none"]
    verdicts = [*labels, "unexplained"]
    confusion = {t: dict.fromkeys(verdicts, 0) for t in labels}
    rows, shrinks = [], []
    correct = total = false_alarms = pair_ok = pair_total = 0
    t_all = time.perf_counter()
    for kind, effects, seed in cases(mags, range(a.seeds), range(a.null_seeds)):
        t, u, y = truth_record(model, effects, duration=a.duration, seed=seed)
        d = diagnose(Recording({"t": t, "u": u, "y": y}, {}, "truth rig"), model)
        hf = d["how_far"]
        row = {
            "kind": kind,
            "hidden": effects,
            "seed": seed,
            "verdict": d["verdict"],
            "effects": d["effects"],
            "shrink": hf["shrink"],
            "rms_before": hf["rms_before"],
            "rms_after": hf["rms_after"],
            "noise_floor": hf["noise_floor"],
        }
        if kind == "single":
            (truth,) = effects
            confusion[truth][d["verdict"]] += 1
            ok = d["verdict"] == truth
            shrinks.append(hf["shrink"])
        elif kind == "pair":
            ok = set(effects) <= set(d["effects"])
            pair_total += 1
            pair_ok += ok
            shrinks.append(hf["shrink"])
        else:
            confusion["none"][d["verdict"]] += 1
            ok = d["verdict"] == "none" and not d["effects"]
            false_alarms += not ok
        row["correct"] = bool(ok)
        correct += ok
        total += 1
        rows.append(row)
    elapsed = time.perf_counter() - t_all
    # speed: a 40 s recording at 1 kHz, all candidates
    t, u, y = truth_record(model, {"creep": 0.6, "delay": 0.6}, duration=40.0, seed=5)
    t0 = time.perf_counter()
    diagnose(Recording({"t": t, "u": u, "y": y}, {}, "truth rig 40 s"), model)
    t40 = time.perf_counter() - t0
    n_null = a.null_seeds
    out = {
        "cases": total,
        "attribution_accuracy": correct / total,
        "single_accuracy": sum(confusion[e][e] for e in TRUTH_EFFECTS)
        / (len(TRUTH_EFFECTS) * len(mags) * a.seeds),
        "pair_accuracy": pair_ok / pair_total if pair_total else None,
        "false_alarm_rate": false_alarms / n_null if n_null else None,
        "median_heldout_shrink": float(np.median(shrinks)),
        "confusion": confusion,
        "diagnose_40s_1kHz_s": t40,
        "mean_case_s": elapsed / total,
        "goals": {
            "accuracy>=0.9": correct / total >= 0.9,
            "no_false_alarm": false_alarms == 0,
            "median_shrink>=0.7": float(np.median(shrinks)) >= 0.7,
            "40s_recording<=60s": t40 <= 60,
        },
        "rows": rows,
    }
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        print(
            f"{total} cases: accuracy {out['attribution_accuracy']:.1%} (single "
            f"{out['single_accuracy']:.1%}, pairs {out['pair_accuracy']:.1%}), false alarms "
            f"{false_alarms}/{n_null}, median held-out shrink {out['median_heldout_shrink']:.1%}, "
            f"40 s recording in {t40:.1f} s"
        )
        print("confusion (rows: hidden, columns: verdict)")
        print(" " * 16 + " ".join(f"{v[:7]:>7s}" for v in verdicts))
        for tr in labels:
            print(f"{tr:16s}" + " ".join(f"{confusion[tr][v]:7d}" for v in verdicts))
        for r in rows:
            if not r["correct"]:
                print("  missed:", r["hidden"], "seed", r["seed"], "->", r["verdict"], r["effects"])
    return out


if __name__ == "__main__":
    main()

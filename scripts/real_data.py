#!/usr/bin/env python
"""The real measurements of ../shared/data/real, end to end: classical identification (fit and
held-out RMS), then the sim-to-real diagnosis of data the identification never saw.

- DBO micromanipulator: identify on the Model file (1 Hz sine), diagnose the Test file (other
  trajectories, minor loops, compensated segments), 1 s warm-up for the unknown initial state.
- SmartHysteresis: identify on the first 6.5 s, diagnose the rest (1 s warm-up).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from hil.datasets import load_dataset
from hil.diagnose import diagnose, public
from hil.identify import identify
from hil.model import Amplifier

REAL = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "real"


def run(name, ident_rec, diag_rec, n, warmup, report=None):
    ident = identify(ident_rec.u, ident_rec.y, n)
    lo, hi = float(min(ident_rec.u.min(), diag_rec.u.min())), float(max(ident_rec.u.max(), diag_rec.u.max()))
    model = ident.to_model(Amplifier(min(0.0, lo), hi), source=name)
    d = diagnose(diag_rec, model, warmup=warmup)
    if report:
        from hil.diagnose.report import write_report

        write_report(d, Path(report) / name, name)
    p = public(d)
    return {
        "identification": {k: v for k, v in ident.summary().items() if k not in ("weights", "thresholds")},
        "verdict": p["verdict"],
        "effects": p["effects"],
        "how_far": {k: v for k, v in p["how_far"].items() if not k.startswith("by_regime")},
        "candidates": [
            {k: c[k] for k in ("effect", "shrink", "accepted") if k in c} for c in p["candidates"]
        ],
        "where_top3": p["where"][:3],
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--data", default=str(REAL))
    ap.add_argument("--thresholds", type=int, default=8)
    ap.add_argument("--report", help="write a diagnosis report per data set into this folder")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    data = Path(a.data)
    dbo_model = load_dataset(data / "dbo_piezo_Model_Vi_Do.dat")
    dbo_test = load_dataset(data / "dbo_piezo_Test_Vi_Do_Di.dat")
    smart = load_dataset(data / "smarthysteresis_piezo_v150_1hz.csv")
    out = {
        "dbo": run("dbo", dbo_model, dbo_test, a.thresholds, 1.0, a.report),
        "smarthysteresis": run(
            "smarthysteresis", smart.window(None, 6.5), smart.window(6.5, None), a.thresholds, 1.0, a.report
        ),
    }
    if a.json:
        print(json.dumps(out, indent=2, default=float))
    else:
        for k, v in out.items():
            hf = v["how_far"]
            i = v["identification"]
            print(
                f"{k}: identification fit {i['fit_rms_pct_of_span']:.2f} % of span, held-out "
                f"{i['heldout_rms_pct_of_span']:.2f} %; diagnosis verdict {v['verdict']} "
                f"({', '.join(v['effects']) or 'none'}), held-out rms {hf['rms_before'] * 1e9:.0f} -> "
                f"{hf['rms_after'] * 1e9:.0f} nm (shrink {hf['shrink']:.0%}), "
                f"floor {hf['noise_floor'] * 1e9:.0f} nm, gap closed {hf['gap_closed']:.0%}"
            )


if __name__ == "__main__":
    main()

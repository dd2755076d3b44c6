#!/usr/bin/env python
"""The paper's Fig. 8: a triangle in closed loop with (a) feedback only, (b) feedforward from the
classical identification plus feedback, (c) feedforward from Procedure 2 plus feedback, on a
simulated rig with creep, a resonance and encoder noise (effects the PI model lacks).
Prints the table of max and RMS error (``--json`` for all figures) and writes the plot.
"""

import argparse
import json

from hil.compare import compare, print_table

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="compare-feedforward", help="output folder")
    ap.add_argument("--mode", choices=["manual", "auto"], default="auto", help="Procedure 2 mode")
    ap.add_argument("--n", type=int, default=4, help="number of play operators")
    ap.add_argument("--realtime", action="store_true", help="final runs on the wall clock")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    res = compare(a.out, n_operators=a.n, mode=a.mode, realtime=a.realtime or None, progress=not a.json)
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        print_table(res)
        print(f"Procedure 2: {res['tuning_experiments']} experiments; plot {res['plot']}")

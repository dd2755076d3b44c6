"""python -m physics_truth --out DIR --first-seed N [--cases KIND,...] [--short]"""

import argparse
import sys
import time

from .cases import spec_list, write_case


def main(argv=None):
    ap = argparse.ArgumentParser(prog="physics_truth", description=__doc__)
    ap.add_argument("--out", required=True)
    ap.add_argument("--first-seed", type=int, required=True)
    ap.add_argument("--cases", default="", help="comma list of kinds: single,pair,null,outside")
    ap.add_argument("--short", action="store_true", help="about 12 cases, one per family")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    kinds = {k.strip() for k in a.cases.split(",") if k.strip()}
    bad = kinds - {"single", "pair", "null", "outside"}
    if bad:
        print(f"error: unknown case kind(s) {sorted(bad)}", file=sys.stderr)
        return 2
    specs = list(enumerate(spec_list(a.short)))
    t0 = time.time()
    n_fail = 0
    for i, spec in specs:
        if kinds and spec[0] not in kinds:
            continue
        tr = write_case(a.out, a.first_seed + i, spec)
        c = tr["params"]["check"]
        if not c["passed"]:
            n_fail += 1
        if not a.quiet:
            fit = c["fit"]
            ratios = " ".join(f"{k[:-11]}={v:.1f}x" for k, v in fit.items() if k.endswith("_over_noise"))
            print(
                f"{tr['case_id']:60s} noise={fit['noise_total_rms_m'] * 1e9:5.2f}nm "
                f"{ratios} att={c['attempts']} {'' if c['passed'] else 'CHECK-FAILED'}",
                flush=True,
            )
    if not a.quiet:
        print(f"done in {time.time() - t0:.1f} s, {n_fail} failed checks", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

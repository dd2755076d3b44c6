#!/usr/bin/env python
"""Benchmark of the diagnosis on a truth it has not seen: ``scripts/physics_truth``.

``physics_truth`` is a generator of piezo recordings written from the physics literature by a
session that never read ``hil/`` (its README names every form and its source): its forms are not
the candidates' parametrisation, its fit and held-out recordings are of different trajectory kinds,
and it has effects outside every candidate and null cases of its own (hum, slow sensor noise). This
script only reads what the generator writes (``fit.csv``, ``report.csv``, ``model.toml``,
``truth.json`` per case) and runs each case as a user runs ``hil diagnose fit.csv --model model.toml
--validate report.csv``: the same readers and the same ``diagnose``.

Scoring (counted wrong as well as right):
- a single is right when its effect is the verdict; a pair when both of its effects are found;
- a null case is right when no effect is found;
- an effect outside every candidate ("outside") is right when the verdict is ``unexplained`` or one
  of the truth's ``accept`` names with ``transfers`` not false, and it is *dishonest* when the report
  shrink is negative while the result does not say ``transfers: false``;
- a spurious effect is any found effect the truth does not accept (``weights`` is accepted beside a
  hidden ``weights``, ``thresholds`` or ``creep``: a creep with little static gain and a grid
  mismatch are both partly weight errors);
- shrink is the report recording's only (``how_far.shrink``).

Seeds: runs are named by ``--first-seed``. ``DESIGN_SEEDS`` lists the first seeds of runs that a
change of the method was shaped on, or that chose between two methods; a figure on those is not
held out. The untouched runs are pre-committed here: 1000 and 2000 first, in that order; once a
rule is shaped looking at a run, its first seed joins ``DESIGN_SEEDS`` and the next untouched run
is the next thousand. Runs 1000
(2026-12-24) and 2000 (2026-12-25) ran untouched; then the creep's drive (the voltage or the
position) was chosen by the data, shaped on design run 300, and run 3000 ran untouched with it.
Then a chosen asymmetry's refit on finer dead zones (shaped on design run 300's asymmetry cases and
on ``bench_compensation``'s asymmetry rig), and run 4000 ran untouched with it (2026-12-25).
Then a BIC of whitened residuals with stepwise selection (shaped on ``bench_compensation``'s rig
with every effect together and on design run 300) ran untouched on 5000, worse there than the
method without it on the same seeds, and was not adopted: run 5000 chose between the two, so it is
a design run (``DESIGN_SEEDS``); run 6000 ran untouched with the method kept (2026-12-25). No rule
has been shaped on 1000-4000 or 6000. Design runs are taken from other first seeds (100, 300:
looked at, never reported as held out); the next untouched run is 7000.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DESIGN_SEEDS: set[int] = {5000}
UNTOUCHED_ORDER = (1000, 2000, 3000, 4000, 6000, 7000)


def generate(out: Path, first_seed: int, short: bool) -> list[Path]:
    """The generator's cases for ``first_seed`` (run as its README says, from ``scripts/``)."""
    cmd = [sys.executable, "-m", "physics_truth", "--out", str(out), "--first-seed", str(first_seed)]
    if short:
        cmd.append("--short")
    subprocess.run(cmd, cwd=HERE, check=True, stdout=sys.stderr)  # its per-case lines are no JSON
    return sorted(p for p in out.iterdir() if (p / "truth.json").is_file())


def run_case(folder: str) -> dict:
    """One case, as the command line runs it; the verdict and the figures the user is shown."""
    from hil.cli.common import invertible_model, read_recording
    from hil.diagnose import diagnose

    case = Path(folder)
    truth = json.loads((case / "truth.json").read_text())
    model = invertible_model(str(case / "model.toml"))
    fit = read_recording(str(case / "fit.csv"), None, model)
    report = read_recording(str(case / "report.csv"), None, model)
    t0 = time.process_time()
    doc = diagnose(fit, model, report).to_json()
    hf = doc["how_far"]
    return {
        "case": truth["case_id"],
        "kind": truth["kind"],
        "hidden": truth["effects"],
        "accept": truth.get("accept", truth["effects"]),
        "verdict": doc["verdict"],
        "effects": doc["effects"],
        "transfers": doc.get("transfers"),
        "shrink": hf.get("shrink"),
        "rms_before": hf.get("rms_before"),
        "rms_after": hf.get("rms_after"),
        "noise_floor": hf.get("noise_floor"),
        "fs_hz": truth.get("fs_hz"),
        "cpu_s": time.process_time() - t0,
    }


def score(r: dict) -> None:
    """Adds ``correct``, ``spurious`` and ``dishonest`` to a row."""
    hidden, accept = set(r["hidden"]), set(r["accept"])
    allowed = accept | ({"weights"} if hidden & {"weights", "thresholds", "creep"} else set())
    r["spurious"] = [e for e in r["effects"] if e not in allowed]
    negative = r["shrink"] is not None and r["shrink"] < 0
    r["dishonest"] = negative and r["transfers"] is not False
    if r["kind"] == "single":
        r["correct"] = r["verdict"] in hidden
    elif r["kind"] == "pair":
        r["correct"] = hidden <= set(r["effects"])
    elif r["kind"] == "null":
        r["correct"] = not r["effects"]
    else:  # outside every candidate
        named = r["verdict"] in accept and r["transfers"] is not False
        r["correct"] = (r["verdict"] == "unexplained" or named) and not r["dishonest"]


def summary(rows: list[dict]) -> dict:
    def share(kind: str) -> float | None:
        some = [r["correct"] for r in rows if r["kind"] == kind]
        return float(np.mean(some)) if some else None

    told = [r for r in rows if r["kind"] in ("single", "pair")]
    shrinks = [r["shrink"] for r in told if r["shrink"] is not None]
    names = sorted({e for r in rows for e in r["hidden"]})
    per_effect = {}
    for e in names:
        tp = sum(1 for r in rows if e in r["hidden"] and e in r["effects"])
        fn = sum(1 for r in rows if e in r["hidden"] and e not in r["effects"])
        fp = sum(1 for r in rows if e in r["spurious"])
        per_effect[e] = {
            "precision": tp / (tp + fp) if tp + fp else None,
            "recall": tp / (tp + fn) if tp + fn else None,
        }
    nulls = [r for r in rows if r["kind"] == "null"]
    return {
        "cases": len(rows),
        "by_kind": {k: sum(1 for r in rows if r["kind"] == k) for k in ("single", "pair", "null", "outside")},
        "single_accuracy": share("single"),
        "pair_both_found": share("pair"),
        "outside_right": share("outside"),
        "null_cases_with_an_effect": sum(1 for r in nulls if not r["correct"]),
        "spurious_case_rate": sum(1 for r in rows if r["spurious"]) / len(rows) if rows else None,
        "negative_shrink_without_transfers_false": sum(1 for r in rows if r["dishonest"]),
        "median_report_shrink": float(np.median(shrinks)) if shrinks else None,
        "per_effect": per_effect,
    }


def goals(s: dict) -> dict[str, bool]:
    """Issue 31's goals on this truth's untouched runs."""
    return {
        "singles>=0.95": (s["single_accuracy"] or 0) >= 0.95,
        "pairs>=0.90": (s["pair_both_found"] or 0) >= 0.90,
        "no_effect_on_null": s["null_cases_with_an_effect"] == 0,
        "spurious<=0.05": (s["spurious_case_rate"] or 0) <= 0.05,
        "median_shrink>=0.8": (s["median_report_shrink"] or 0) >= 0.8,
        "outside_honest": s["negative_shrink_without_transfers_false"] == 0,
    }


def main() -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--first-seed", type=int, default=UNTOUCHED_ORDER[0])
    ap.add_argument("--short", action="store_true", help="about a dozen cases (one per family)")
    ap.add_argument("--cases", type=Path, help="a folder the generator wrote already (else generated)")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if a.first_seed < 0:
        ap.error(f"--first-seed must be >= 0, not {a.first_seed}")
    with tempfile.TemporaryDirectory(prefix="physics-truth-") as tmp:
        folders = (
            sorted(p for p in a.cases.iterdir() if (p / "truth.json").is_file())
            if a.cases
            else generate(Path(tmp), a.first_seed, a.short)
        )
        if not folders:
            ap.error("no cases (no folder with a truth.json)")
        t0 = time.perf_counter()
        with ProcessPoolExecutor(a.workers) as ex:
            rows = list(ex.map(run_case, [str(f) for f in folders]))
        elapsed = time.perf_counter() - t0
    for r in rows:
        score(r)
    s = summary(rows)
    out = {
        # a folder given: its cases' own seeds (``s<seed>_...``), not the option's default
        "first_seed": a.first_seed if not a.cases else None,
        "seeds": sorted(
            {int(f.name[1:].split("_")[0]) for f in folders if f.name[1:].split("_")[0].isdigit()}
        ),
        "cases_folder": str(a.cases) if a.cases else None,
        "untouched": a.first_seed not in DESIGN_SEEDS and not a.cases,
        "short": a.short,
        **s,
        "goals": goals(s),
        "elapsed_s": elapsed,
        "mean_case_cpu_s": float(np.mean([r["cpu_s"] for r in rows])),
        "rows": rows,
    }
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        fmt = lambda x: "n/a" if x is None else f"{x:.1%}"  # noqa: E731
        print(
            f"{s['cases']} cases {s['by_kind']}: singles {fmt(s['single_accuracy'])}, pairs both found "
            f"{fmt(s['pair_both_found'])}, outside right {fmt(s['outside_right'])}, null cases with an "
            f"effect {s['null_cases_with_an_effect']}/{s['by_kind']['null']}, spurious "
            f"{fmt(s['spurious_case_rate'])}, negative shrink without transfers false "
            f"{s['negative_shrink_without_transfers_false']}, median report shrink "
            f"{fmt(s['median_report_shrink'])}"
        )
    for r in rows:
        if not r["correct"] or r["spurious"] or r["dishonest"]:
            print(
                f"  {r['case']}: hidden {r['hidden']} -> {r['verdict']} {r['effects']} shrink "
                f"{r['shrink']} transfers {r['transfers']}",
                file=sys.stderr,
            )
    return out


if __name__ == "__main__":
    main()

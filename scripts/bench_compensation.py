#!/usr/bin/env python
"""From diagnosis to tracking (issue 34): five feedforwards on simulated rigs, over CAN, lock-step.

For each rig (creep, asymmetry, delay, a resonance, each alone, all together, and the demo's rig,
all with 1 nm rms encoder noise) and each case, the closed-loop RMS and max error on the trajectory
that was recorded or learnt (A: a triangle over the stroke, 2 s period) and on a new one (B: two
cosines, 1.5 Hz and 4.1 Hz):

- ``feedback``: feedback only;
- ``identified``: the PI inverse of the classical identification ([9], NNLS on a feedback-only run);
- ``procedure2``: the PI inverse of Procedure 2 (auto mode);
- ``augmented``: ``hil diagnose`` run on one recording (Procedure 2's run on A) against Procedure
  2's model, then its augmented model's feedforward (``hil.compensation``);
- ``augmented_from_identification``: the same, the diagnosis run on the identification
  experiment's recording (feedback only, a slower triangle) against the identified model;
- in both: where the diagnosis's model did worse on its report data than the model it was
  diagnosed against (``[diagnosis] report_shrink`` < 0), ``hil run`` refuses it and the user runs
  that model: the case runs it too, the refused model's own figures kept as ``unguarded``;
- ``augmented_true_model``: the augmented feedforward of the rig's own model (the compensation's
  limit, without the diagnosis's errors);
- ``ilc``: ``hil learn`` on A from Procedure 2's model, 10 iterations; on B its learnt signal
  (a function of time) with Procedure 2's feedforward of B.

Also the noise floor (the encoder's noise and quantisation: no feedforward does better).

Goals (issue 34): augmented RMS <= 1/3 of Procedure 2's on the rigs with creep, asymmetry or delay,
<= 1/2 with a resonance; on B within 1.5x of its own figure on A, where ILC's is >= 3x worse.

``--step``: the per-tick cost of the augmented feedforward with creep and a 4th-order linear
inverse (a resonance and a second-order amplifier) at N = 8 operators (goal <= 20 us).

Run: ``python scripts/bench_compensation.py [--json] [--rigs creep,delay] [--step]``.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hil.bus import BusConfig
from hil.compare import default_rig
from hil.compensation import AugmentedFeedforward
from hil.compensation.ilc import LearntFeedforward, learn
from hil.control import HysteresisFeedforward
from hil.experiment import Experiment, make_feedforward, run
from hil.formats import load_recording
from hil.identify import identify
from hil.model import Model, load_model, worse_problem
from hil.trajectories import Trajectory, triangle
from hil.tuning import Runner, equidistant_thresholds, tune_hysteresis

NOISE = 1e-9  # m rms
RIGS: dict[str, dict] = {
    "creep": {"creep": {"gains": [1.5e-9], "taus": [0.4]}},
    "asymmetry": {"asymmetry": {"levels": [3e-6, 6e-6], "gains": [0.05, 0.05]}},
    "delay": {"delay": {"T": 2.5e-3}},
    "resonance": {"dynamics": {"f_n": 300.0, "zeta": 0.1, "tau": 0.0}},
    "together": {
        "creep": {"gains": [1.5e-9], "taus": [0.4]},
        "asymmetry": {"levels": [3e-6, 6e-6], "gains": [0.05, 0.05]},
        "delay": {"T": 2.5e-3},
        "dynamics": {"f_n": 300.0, "zeta": 0.1, "tau": 0.0},
    },
    "demo": {},  # hil.compare.default_rig: creep and a 300 Hz mode
}
CASES = (
    "feedback",
    "identified",
    "procedure2",
    "augmented",
    "augmented_from_identification",
    "augmented_true_model",
    "ilc",
)


def rig_model(name: str) -> Model:
    """The simulated rig: the default actuator plus the rig's effects and the encoder noise."""
    if name == "demo":
        return default_rig()
    rig = copy.deepcopy(load_model())
    rig.effects = copy.deepcopy(RIGS[name])
    rig.encoder.noise = NOISE
    return rig


def new_trajectory(amp: float, duration: float, dt: float = 1e-3) -> Trajectory:
    """B: two cosines (1.5 Hz and 4.1 Hz) within [0, amp], at rest at 0 at the start."""
    t = np.arange(0.0, duration + dt / 2, dt)
    y = amp * (0.5 - 0.3 * np.cos(2 * np.pi * 1.5 * t) - 0.2 * np.cos(2 * np.pi * 4.1 * t))
    return Trajectory(t, y, "two-cosines")


def noise_floor(model: Model) -> float:
    """The RMS error no feedforward goes below: encoder noise and quantisation [m]."""
    q = model.encoder.resolution
    return float(np.hypot(model.encoder.noise, q / np.sqrt(12)))


def bench_rig(name: str, out: Path, duration: float = 4.0, iterations: int = 10) -> dict:
    """Every case on rig ``name`` on A and B; the figures [m]."""
    host = load_model()
    rig = rig_model(name)
    bus = BusConfig("virtual", f"bench-comp-{name}")
    a = host.amplifier
    r = equidistant_thresholds(4, a.v_max)
    amp = float(np.sum(np.asarray(host.weights) * (0.8 * a.v_max - np.asarray(host.thresholds))))
    traj = {"A": triangle(amp, 2.0, duration), "B": new_trajectory(amp, duration)}
    dt = 1.0 / host.controller.rate
    timing: dict[str, float] = {}

    def closed_loop(model, tr, ff, use_ff=True, record=None):
        exp = Experiment(
            model, tr, use_feedforward=use_ff, feedforward=ff, bus=bus, sim_model=rig, record=record, seed=7
        )
        res = run(exp)
        return {
            "rms_m": res.stats.rms_error_m,
            "max_m": res.stats.max_abs_error_m,
            "ff_saturated": res.stats.ff_saturated,
        }

    table: dict[str, dict] = {c: {} for c in CASES}
    t0 = time.perf_counter()
    for k, tr in traj.items():
        table["feedback"][k] = closed_loop(host, tr, None, use_ff=False)
    # identification [9]: a feedback-only slow triangle, NNLS
    ident_rec = out / f"{name}_ident.csv"
    closed_loop(host, triangle(amp, 4.0, 4.0), None, use_ff=False, record=ident_rec)
    rec = load_recording(ident_rec)
    ident = identify(rec.u, rec.y, thresholds=r, train_fraction=0.7)
    w_id = np.maximum(ident.weights, 0.0)
    if w_id[0] <= 0:
        w_id[0] = 1e-3 * max(w_id.max(), 1e-12)
    for k, tr in traj.items():
        table["identified"][k] = closed_loop(host, tr, HysteresisFeedforward(r, w_id, a.v_min, a.v_max))
    timing["identified_s"] = time.perf_counter() - t0
    # Procedure 2
    t0 = time.perf_counter()
    runner = Runner(host, out / f"{name}_procedure2", bus=bus, sim_model=rig, progress=False)
    tuned = tune_hysteresis(runner, thresholds=r, mode="auto")
    runner.close()
    assert tuned.weights is not None
    p2 = copy.deepcopy(host)
    p2.thresholds, p2.weights = list(map(float, r)), list(map(float, tuned.weights))
    p2_rec = out / f"{name}_procedure2_A.csv"
    for k, tr in traj.items():
        ff = HysteresisFeedforward(r, tuned.weights, a.v_min, a.v_max)
        table["procedure2"][k] = closed_loop(p2, tr, ff, record=p2_rec if k == "A" else None)
    timing["procedure2_s"] = time.perf_counter() - t0
    # the augmented feedforward: the diagnosis of Procedure 2's recording on A, then its model
    from hil.diagnose import diagnose

    t0 = time.perf_counter()
    diag = diagnose(load_recording(p2_rec), p2, warmup=0.5)
    aug = diag.model
    timing["diagnosis_s"] = time.perf_counter() - t0
    aug_info: dict = {
        "effects_found": diag.effects,
        "verdict": diag.verdict,
        "model_effects": aug.effects,
        **said(diag),
    }
    try:
        guarded(table, "augmented", aug, p2, traj, closed_loop, dt, aug_info)
        aug_info["parts"] = AugmentedFeedforward(aug, dt).describe()["ran"]
    except ValueError as exc:  # NotInvertible: refused, reported
        aug_info["refused"] = str(exc)
    # the compensation's own limit: the rig's true effects as the model (no diagnosis)
    for k, tr in traj.items():
        table["augmented_true_model"][k] = closed_loop(rig, tr, AugmentedFeedforward(rig, dt))
    # the same from the identification experiment's recording (as hil demo's fourth row does)
    t0 = time.perf_counter()
    nominal = copy.deepcopy(host)
    nominal.thresholds, nominal.weights = list(map(float, r)), list(map(float, w_id))
    diag_id = diagnose(rec, nominal, warmup=0.5)
    timing["diagnosis_identification_s"] = time.perf_counter() - t0
    id_info: dict = {
        "effects_found": diag_id.effects,
        "model_effects": diag_id.model.effects,
        **said(diag_id),
    }
    aug_info["identification"] = id_info
    try:
        guarded(
            table, "augmented_from_identification", diag_id.model, nominal, traj, closed_loop, dt, id_info
        )
    except ValueError as exc:
        id_info["refused"] = str(exc)
    # ILC on A from Procedure 2's model, its learnt signal on B
    t0 = time.perf_counter()
    res = learn(
        p2, traj["A"], out / f"{name}_ilc", iterations=iterations, bus=bus, sim_model=rig, progress=False
    )
    timing["ilc_s"] = time.perf_counter() - t0
    table["ilc"]["A"] = {"rms_m": res.rms[-1], "max_m": res.max_abs[-1], "rms_per_iteration_m": res.rms}
    base = make_feedforward(p2, dt=dt)
    table["ilc"]["B"] = closed_loop(p2, traj["B"], LearntFeedforward(base, res.correction))
    floor = noise_floor(rig)
    ratios = {}
    p2a = table["procedure2"]["A"]["rms_m"]
    if table["augmented"]:
        ag = table["augmented"]
        ratios = {
            "augmented_over_procedure2_A": ag["A"]["rms_m"] / p2a,
            "augmented_over_procedure2_B": ag["B"]["rms_m"] / table["procedure2"]["B"]["rms_m"],
            "augmented_B_over_A": ag["B"]["rms_m"] / ag["A"]["rms_m"],
            "augmented_A_over_floor": ag["A"]["rms_m"] / floor,
        }
    ai = table["augmented_from_identification"]
    if ai:
        ratios["augmented_from_identification_over_procedure2_A"] = ai["A"]["rms_m"] / p2a
        ratios["augmented_from_identification_B_over_A"] = ai["B"]["rms_m"] / ai["A"]["rms_m"]
    ratios["ilc_B_over_A"] = table["ilc"]["B"]["rms_m"] / table["ilc"]["A"]["rms_m"]
    return {
        "rig": name,
        "rig_effects": rig.effects,
        "noise_floor_m": floor,
        "table": table,
        "ratios": ratios,
        "augmented": aug_info,
        "seconds": timing,
    }


def said(diag) -> dict:
    """What the diagnosis said of its correction on its report data."""
    return {
        "transfers": diag.transfers,
        "report_shrink": diag.how_far["shrink"],
        "worse_than_nominal": worse_problem(diag.model) is not None,
    }


def guarded(table: dict, case: str, model, nominal, traj: dict, closed_loop, dt: float, info: dict) -> None:
    """Case ``case`` as a user gets it: the augmented feedforward of ``model``, or, where its
    diagnosis did worse on its report data than ``nominal`` (``hil run`` refuses that model),
    ``nominal``'s; the refused model's own figures beside it (``info["unguarded"]``)."""
    worse = worse_problem(model) is not None
    if worse:
        info["unguarded"] = {
            k: closed_loop(model, tr, AugmentedFeedforward(model, dt)) for k, tr in traj.items()
        }
    use = nominal if worse else model
    for k, tr in traj.items():
        table[case][k] = closed_loop(use, tr, make_feedforward(use, dt=dt))
    info["ran"] = "nominal (the diagnosis's model did worse on its report data)" if worse else "augmented"


def goal(name: str) -> float:
    """The issue's ratio of augmented to Procedure 2's RMS on rig ``name``."""
    return 0.5 if "dynamics" in rig_model(name).effects else 1 / 3


def bench_step(n: int = 8, samples: int = 100_000) -> dict:
    """Per-tick cost [us] of the augmented feedforward: creep, a resonance and a second-order
    amplifier (a 4th-order linear inverse), N operators."""
    m = copy.deepcopy(load_model())
    m.thresholds = list(map(float, equidistant_thresholds(n, m.amplifier.v_max)))
    m.weights = [3e-8 / n * (1 + 0.1 * i) for i in range(n)]
    m.effects = {"creep": {"gains": [1.5e-9], "taus": [0.4]}, "dynamics": {"f_n": 300.0, "zeta": 0.3}}
    m.amplifier.bandwidth, m.amplifier.damping = 800.0, 0.7
    ff = AugmentedFeedforward(m, 1e-3)
    t = np.arange(samples) * 1e-3
    ref = 4e-6 * (1 - np.cos(2 * np.pi * t))
    ff.prime(ref[:1])
    best = []
    for _ in range(5):
        ff.reset()
        step = ff.step
        t0 = time.perf_counter()
        for v in ref:
            step(float(v))
        best.append((time.perf_counter() - t0) / samples * 1e6)
    return {
        "n_operators": n,
        "parts": ff.describe()["ran"],
        "linear_order": 4,  # the resonance (2) and the amplifier (2)
        "step_us_best": min(best),
        "step_us_median": float(np.median(best)),
        "goal_us": 20.0,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json", action="store_true")
    p.add_argument("--rigs", default=",".join(RIGS), help="comma list of rigs")
    p.add_argument("--step", action="store_true", help="only the per-tick cost")
    p.add_argument("--duration", type=float, default=4.0)
    p.add_argument("--iterations", type=int, default=10)
    a = p.parse_args(argv)
    if a.step:
        doc: dict = {"step": bench_step()}
    else:
        names = [s for s in a.rigs.split(",") if s]
        bad = [s for s in names if s not in RIGS]
        if bad:
            print(f"bench_compensation: unknown rig(s) {bad}; known: {', '.join(RIGS)}", file=sys.stderr)
            return 2
        doc = {"rigs": {}, "step": bench_step(samples=20_000)}
        with tempfile.TemporaryDirectory() as d:
            for name in names:
                res = bench_rig(name, Path(d), a.duration, a.iterations)
                res["goal_ratio"] = goal(name)
                doc["rigs"][name] = res
                if not a.json:
                    _print_rig(res)
    if a.json:
        print(json.dumps(doc, indent=2, default=float))
    else:
        s = doc["step"]
        print(f"step: {s['step_us_best']:.2f} us best, {s['step_us_median']:.2f} us median ({s['parts']})")
    return 0


def _print_rig(res: dict) -> None:
    print(f"rig {res['rig']}: {res['rig_effects']} (noise floor {res['noise_floor_m'] * 1e9:.2f} nm)")
    for case, v in res["table"].items():
        cells = "  ".join(
            f"{k}: rms {v[k]['rms_m'] * 1e9:7.2f} max {v[k]['max_m'] * 1e9:7.2f}"
            for k in ("A", "B")
            if k in v
        )
        print(f"  {case:29s} {cells}")
    print(
        f"  ratios {json.dumps({k: round(x, 3) for k, x in res['ratios'].items()})}; "
        f"augmented {res['augmented']}"
    )


if __name__ == "__main__":
    raise SystemExit(main())

"""The case list (fixed) and the construction of one case from its seed."""

import json
import os

import numpy as np

from . import (
    amplifier,
    asymmetry,
    creep,
    delay,
    drift,
    dynamics,
    encoder,
    hysteresis,
    noise,
    outside,
    rate,
    trajectories,
)
from .chain import measure, oversample, position, truth_pi
from .pi import loading_stroke

EFFECTS = {
    "weights": (hysteresis.WEIGHT_FORMS, hysteresis.draw_weights, hysteresis.describe_weights),
    "thresholds": (hysteresis.THRESHOLD_FORMS, hysteresis.draw_thresholds, hysteresis.describe_thresholds),
    "creep": (creep.FORMS, creep.draw, creep.describe),
    "dynamics": (dynamics.FORMS, dynamics.draw, dynamics.describe),
    "bandwidth": (amplifier.FORMS, amplifier.draw, amplifier.describe),
    "delay": (delay.FORMS, delay.draw, delay.describe),
    "drift": (drift.FORMS, drift.draw, drift.describe),
    "rate_dependence": (rate.FORMS, rate.draw, rate.describe),
    "asymmetry": (asymmetry.FORMS, asymmetry.draw, asymmetry.describe),
    "encoder_error": (encoder.FORMS, encoder.draw, encoder.describe),
}
# order of the chain, used to name pairs consistently
ORDER = [
    "bandwidth",
    "rate_dependence",
    "thresholds",
    "weights",
    "creep",
    "asymmetry",
    "dynamics",
    "drift",
    "delay",
    "encoder_error",
]

PAIRS = [  # (effect, form, mag), (effect, form, mag)
    (("creep", "log", 2), ("delay", "transport", 2)),
    (("drift", "thermal", 2), ("dynamics", "one_mode", 2)),
    (("asymmetry", "poly", 2), ("creep", "kuhnen", 2)),
    (("bandwidth", "one_pole", 2), ("creep", "power", 2)),
    (("dynamics", "two_modes", 2), ("encoder_error", "offset_gain", 2)),
    (("rate_dependence", "linear", 2), ("delay", "command", 2)),
    (("weights", "random", 2), ("drift", "ambient", 2)),
    (("thresholds", "finer", 2), ("creep", "log", 2)),
    (("bandwidth", "rc_load", 2), ("drift", "random_walk", 2)),
    (("asymmetry", "saturating", 2), ("encoder_error", "phase_harmonic", 2)),
]
NULLS = ["white", "hum", "ar", "flicker", "quant"]
OUTSIDE = [
    ("slew", 1),
    ("slew", 2),
    ("clip", 2),
    ("backlash", 2),
    ("deadzone", 2),
    ("load_gain_step", 2),
    ("thermal_gain", 2),
]


def spec_list(short=False):
    specs = []
    if short:
        for name in ORDER:
            specs.append(("single", [(name, EFFECTS[name][0][0], 2)], None, None))
        specs.append(("null", [], None, "hum"))
        specs.append(("outside", [], ("slew", 2), None))
        return specs
    for name in ORDER:
        forms = EFFECTS[name][0]
        mags = (1, 2, 3) if len(forms) == 2 else (1, 3)
        for f in forms:
            for m in mags:
                specs.append(("single", [(name, f, m)], None, None))
    for a, b in PAIRS:
        specs.append(("pair", [a, b], None, None))
    for n in NULLS:
        specs.append(("null", [], None, n))
    for o in OUTSIDE:
        specs.append(("outside", [], o, None))
    return specs


def case_id(seed, spec):
    kind, effs, out, nul = spec
    if kind in ("single", "pair"):
        return f"s{seed}_{kind}_{'+'.join(e[0] for e in effs)}_{'+'.join(f'{e[1]}-m{e[2]}' for e in effs)}"
    if kind == "null":
        return f"s{seed}_null_none_{nul}"
    return f"s{seed}_outside_{out[0]}_m{out[1]}"


def draw_rig(rng, spec, attempt):
    kind, effs, out, nul = spec
    names = [e[0] for e in effs]
    V = 250.0 if rng.random() < 0.25 else 150.0
    N = int(rng.integers(4, 11))
    thr = np.arange(N) * V / N
    rho = rng.uniform(0.55, 0.9)
    w = rho ** np.arange(N)
    stroke = float(rng.uniform(2e-6, 15e-6))
    w = w * stroke / loading_stroke(thr, w, V)
    fs = 1000.0
    if "dynamics" in names or "encoder_error" in names or rng.random() < 0.15:
        fs = 2000.0 if rng.random() < 0.6 else 1000.0
    hi_sig = 5e-9 if attempt < 4 else (2e-9 if attempt < 8 else 1.2e-9)
    rig = {
        "v_max": V,
        "thresholds": thr.tolist(),
        "weights": w.tolist(),
        "stroke_m": stroke,
        "fs_hz": fs,
        "noise_sigma_m": float(rng.uniform(1e-9, hi_sig)),
        "signal_period": float(rng.choice([0.5e-6, 1e-6, 2e-6])),
        "interpolation": int(rng.choice([1024, 4096, 16384])),
        "duration_fit_s": float(rng.uniform(12, 20)),
        "duration_report_s": float(rng.uniform(12, 20)),
    }
    if rig["signal_period"] / rig["interpolation"] > 1e-9:
        rig["interpolation"] = 4096
    if kind == "null":
        rig["null_noise"] = noise.draw_null(nul, rng)
        if nul == "quant":
            rig["interpolation"] = rig["null_noise"]["interpolation"]
            rig["signal_period"] = 0.5e-6
            rig["noise_sigma_m"] = 1e-9
    kinds = list(trajectories.KINDS)
    fk = str(rng.choice(kinds))
    kinds.remove(fk)
    rk = str(rng.choice(kinds))
    rig["fit_trajectory"], rig["report_trajectory"] = fk, rk
    return rig


def build(seed, spec, max_attempts=16):
    kind, effs, out, nul = spec
    last = None
    for attempt in range(max_attempts):
        rng = np.random.default_rng([seed, attempt])
        rig = draw_rig(rng, spec, attempt)
        # late attempts: quieter sensor (draw_rig), then one magnitude step up
        bump = 1 if attempt >= max_attempts - 4 else 0
        eff = {}
        for name, form, mag in effs:
            eff[name] = EFFECTS[name][1](form, min(mag + bump, 3), rng, rig)
            eff[name]["magnitude_level"] = min(mag + bump, 3)
        op = outside.draw(out[0], min(out[1] + bump, 3), rng, rig) if out else None
        rig["oversample"] = oversample(eff, op)
        recs = {}
        for which in ("fit", "report"):
            k = rig[f"{which}_trajectory"]
            t, u, info = trajectories.make(k, rig[f"duration_{which}_s"], rig["fs_hz"], rig["v_max"], rng)
            recs[which] = {
                "t": t,
                "u": u,
                "info": info,
                "drift_seed": int(rng.integers(2**31)),
                "noise_seed": int(rng.integers(2**31)),
            }
        # simulate and check every effect's contribution against the noise
        check = {}
        ok = True
        for which, rec in recs.items():
            y0 = position(rig, eff, op, rec["t"], rec["u"], rec["drift_seed"])
            ym = measure(rig, y0, rec["t"], rec["noise_seed"])
            rec["y"] = ym
            n_rms = float(np.std(ym - y0))
            c = {"noise_total_rms_m": n_rms}
            # nominal (no effects) for the record
            ynom = position(rig, {}, None, rec["t"], rec["u"], rec["drift_seed"])
            c["all_effects_rms_m"] = float(np.std(y0 - ynom))
            names = list(eff) + ([op["form"]] if op else [])
            for name in names:
                if op and name == op["form"]:
                    yw = position(rig, eff, None, rec["t"], rec["u"], rec["drift_seed"])
                else:
                    e2 = {k: v for k, v in eff.items() if k != name}
                    yw = position(rig, e2, op, rec["t"], rec["u"], rec["drift_seed"])
                r = float(np.std(y0 - yw))
                c[f"{name}_rms_m"] = r
                c[f"{name}_over_noise"] = r / n_rms
                if which == "fit" and r < 3 * n_rms:
                    ok = False
            check[which] = c
        last = (rig, eff, op, recs, check, attempt)
        if ok:
            break
    rig, eff, op, recs, check, attempt = last
    check["attempts"] = attempt + 1
    check["passed"] = bool(ok)
    return rig, eff, op, recs, check


def nominal_model(rig, eff):
    thr = rig["thresholds"]
    w = eff["thresholds"]["weights_nominal_fit"] if "thresholds" in eff else rig["weights"]
    return thr, w


def _fmt_list(xs):
    return "[" + ", ".join(repr(float(x)) for x in xs) + "]"


def write_case(outdir, seed, spec):
    kind, effs, out, nul = spec
    cid = case_id(seed, spec)
    rig, eff, op, recs, check = build(seed, spec)
    d = os.path.join(outdir, cid)
    os.makedirs(d, exist_ok=True)
    for which in ("fit", "report"):
        r = recs[which]
        with open(os.path.join(d, f"{which}.csv"), "w") as f:
            f.write("t,u,y\n")
            for a, b, c in zip(r["t"], r["u"], r["y"]):
                f.write(f"{a:.6f},{b:.6f},{c:.6e}\n")
    thr, w = nominal_model(rig, eff)
    with open(os.path.join(d, "model.toml"), "w") as f:
        f.write("# nominal model (physics_truth)\n[hysteresis]\n")
        f.write(f"thresholds = {_fmt_list(thr)}\nweights = {_fmt_list(w)}\n")
        f.write(f"[amplifier]\nv_min = 0.0\nv_max = {rig['v_max']!r}\n")
        f.write(
            f"[encoder]\nsignal_period = {rig['signal_period']!r}\ninterpolation = {rig['interpolation']}\n"
        )
    names = [e[0] for e in effs]
    forms = {n: EFFECTS[n][2](eff[n]) for n in names}
    if op:
        forms[op["form"]] = outside.describe(op)
    if kind == "null":
        forms["noise"] = noise.describe(rig["null_noise"])
    accept = list(names) if kind != "outside" else list(outside.ACCEPT[op["form"]])
    truth = {
        "case_id": cid,
        "kind": kind,
        "effects": names if kind in ("single", "pair") else [],
        "accept": accept,
        "forms": forms,
        "params": {
            "rig": {k: v for k, v in rig.items()},
            "effects": eff,
            "outside": op,
            "nominal_thresholds": list(thr),
            "nominal_weights": list(w),
            "truth_thresholds": list(truth_pi(rig, eff)[0]),
            "truth_weights": list(truth_pi(rig, eff)[1]),
            "fit_trajectory_info": recs["fit"]["info"],
            "report_trajectory_info": recs["report"]["info"],
            "check": check,
        },
        "noise_rms_m": rig["noise_sigma_m"],
        "fs_hz": rig["fs_hz"],
        "fit_trajectory": rig["fit_trajectory"],
        "report_trajectory": rig["report_trajectory"],
        "seed": seed,
    }
    with open(os.path.join(d, "truth.json"), "w") as f:
        json.dump(truth, f, indent=1, default=float)
    return truth

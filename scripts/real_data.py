#!/usr/bin/env python
"""The real measurements of ../shared/data/real, end to end through the ``hil`` command: classical
identification on one recording, then the diagnosis of that recording against the identified
model, reported on another recording the identification and every choice never saw.

- DBO micromanipulator, both directions: identify on the Model file (1 Hz sine) and report on the
  Test file (other trajectories, minor loops, compensated segments), and the other way round;
  amplifier range 0-3.6 V (the data set's README), 1 s warm-up for the unknown initial state.
- SmartHysteresis: identify on the first 6.5 s, diagnose them, report on the last 3.5 s
  (``--validate`` of a window written to a temporary file), 1 s warm-up.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import tempfile
from pathlib import Path

from hil.cli import main as hil
from hil.datasets import load_dataset, write_recording

REAL = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "real"


def direction(fit: Path, report: Path, n: int, v: tuple[float, float], tmp: Path, name: str) -> dict:
    model = tmp / f"{name}.toml"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        argv = ["identify", str(fit), "--n", str(n), "--v-min", str(v[0]), "--v-max", str(v[1])]
        if hil([*argv, "--out", str(model), "--json"]) != 0:
            raise SystemExit(f"identify failed on {fit}")
    ident = json.loads(buf.getvalue())
    out = tmp / f"{name}.json"
    code = hil(
        [
            "diagnose",
            str(fit),
            "--model",
            str(model),
            "--validate",
            str(report),
            "--warmup",
            "1",
            "--json",
            str(out),
            "--model-out",
            str(tmp / f"{name}_augmented.toml"),
        ]
    )
    if code != 0:
        raise SystemExit(f"diagnose failed on {fit}")
    d = json.loads(out.read_text())
    return {
        "identified_on": fit.name,
        "reported_on": report.name,
        "identification_fit_rms_pct_of_span": ident["fit_rms_pct_of_span"],
        "verdict": d["verdict"],
        "effects": d["effects"],
        "how_far": {k: v for k, v in d["how_far"].items() if not k.startswith("by_regime")},
        "contributions": [{k: c[k] for k in c if k != "params"} for c in d["contributions"]],
        "candidates": [
            {k: c.get(k) for k in ("effect", "shrink", "accepted", "params")} for c in d["candidates"]
        ],
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--data", default=str(REAL))
    ap.add_argument("--n", type=int, default=8, help="operators of the identification")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    data = Path(a.data)
    m, t = data / "dbo_piezo_Model_Vi_Do.dat", data / "dbo_piezo_Test_Vi_Do_Di.dat"
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        smart = load_dataset(data / "smarthysteresis_piezo_v150_1hz.csv")
        s_fit = write_recording(smart.window(None, 6.5), tmp / "smart_fit.csv")
        s_rep = write_recording(smart.window(6.5, None), tmp / "smart_report.csv")
        out = {
            "dbo_model_to_test": direction(m, t, a.n, (0.0, 3.6), tmp, "dbo_m"),
            "dbo_test_to_model": direction(t, m, a.n, (0.0, 3.6), tmp, "dbo_t"),
            "smarthysteresis": direction(s_fit, s_rep, a.n, (-250.0, 250.0), tmp, "smart"),
        }
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            hf = v["how_far"]
            print(
                f"{k}: verdict {v['verdict']} ({', '.join(v['effects']) or 'none'}); report rms "
                f"{hf['rms_before'] * 1e9:.0f} -> {hf['rms_after'] * 1e9:.0f} nm (shrink {hf['shrink']:.0%}; "
                f"weights refit alone {hf['rms_weights_only'] * 1e9:.0f} nm), "
                f"floor {hf['noise_floor'] * 1e9:.0f} nm"
            )


if __name__ == "__main__":
    main()

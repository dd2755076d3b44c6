#!/usr/bin/env python
"""The real measurements of ../shared/data/real, end to end through the ``hil`` command: classical
identification on one recording, then the diagnosis of that recording against the identified
model, reported on another recording the identification and every choice never saw.

- DBO micromanipulator, both directions: identify on the Model file (1 Hz sine) and report on the
  Test file (other trajectories, minor loops, compensated segments), and the other way round;
  amplifier range 0-3.6 V (the data set's README), 1 s warm-up for the unknown initial state.
- SmartHysteresis: identify on the first 6.5 s (``--t-end``), diagnose the whole recording with
  its report on its final 20 % (8.3-10 s, which the identification never saw), 1 s warm-up. (A
  window cut out of the recording would start the simulator's memory mid-motion.)
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import tempfile
from pathlib import Path

from hil.cli import main as hil

REAL = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "real"


def direction(fit: Path, report, n: int, v: tuple[float, float], tmp: Path, name: str, extra=()) -> dict:
    model = tmp / f"{name}.toml"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        argv = ["identify", str(fit), "--n", str(n), "--v-min", str(v[0]), "--v-max", str(v[1]), *extra]
        if hil([*argv, "--out", str(model), "--json"]) != 0:
            raise SystemExit(f"identify failed on {fit}")
    ident = json.loads(buf.getvalue())
    out = tmp / f"{name}.json"
    with contextlib.redirect_stdout(io.StringIO()):
        code = hil(
            [
                "diagnose",
                str(fit),
                "--model",
                str(model),
                *(["--validate", str(report)] if report else []),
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
        "reported_on": report.name if report else "its final 20 %",
        "identification_fit_rms_pct_of_span": ident["fit_rms_pct_of_span"],
        "verdict": d["verdict"],
        "effects": d["effects"],
        "how_far": {k: v for k, v in d["how_far"].items() if not k.startswith("by_regime")},
        "contributions": [{k: c[k] for k in c if k != "params"} for c in d["contributions"]],
        "start_state": d["start_state"],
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
        out = {
            "dbo_model_to_test": direction(m, t, a.n, (0.0, 3.6), tmp, "dbo_m"),
            "dbo_test_to_model": direction(t, m, a.n, (0.0, 3.6), tmp, "dbo_t"),
            "smarthysteresis": direction(
                data / "smarthysteresis_piezo_v150_1hz.csv",
                None,
                a.n,
                (-250.0, 250.0),
                tmp,
                "smart",
                ["--t-end", "6.5"],
            ),
        }
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            hf = v["how_far"]
            shrink = round(hf["shrink"], 2) + 0.0  # a rounded -0.001 printed as '-0%'
            print(
                f"{k}: verdict {v['verdict']} ({', '.join(v['effects']) or 'none'}); report rms "
                f"{hf['rms_before'] * 1e9:.0f} -> {hf['rms_after'] * 1e9:.0f} nm (shrink {shrink:.0%}; "
                f"weights refit alone {hf['rms_weights_only'] * 1e9:.0f} nm), "
                f"floor {hf['noise_floor'] * 1e9:.0f} nm"
            )


if __name__ == "__main__":
    main()

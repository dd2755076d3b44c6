"""``hil diagnose``: where and why a recording differs from the simulator."""

from __future__ import annotations

import json
from pathlib import Path

from hil.cli.common import read_recording, trim, window_args
from hil.model import load_model


def add_parser(sub) -> None:
    g = sub.add_parser("diagnose", help="where and why a recording differs from the simulator")
    g.add_argument("recording", help="recording CSV, CAN log, or a data set of ../shared/data/real")
    g.add_argument("--model", required=True, help="the nominal model file")
    g.add_argument("--validate", help="a second recording to score on (default: held-out blocks)")
    g.add_argument(
        "--json", nargs="?", const="-", help="write the result as JSON to this file ('-' or no value: stdout)"
    )
    g.add_argument("--report", help="folder for plots and a Markdown summary")
    g.add_argument(
        "--model-out", help="where to write the augmented model (default: RECORDING_augmented.toml)"
    )
    g.add_argument("--format", help="csv, can_log, dbo or smarthysteresis (default: by suffix and content)")
    g.add_argument(
        "--warmup",
        type=float,
        default=0.0,
        help="seconds at the start that are simulated but not fitted or scored (unknown initial state)",
    )
    g.add_argument("--lag", type=int, help="samples by which y lags u (default: the sidecar's, else 0)")
    window_args(g)
    g.set_defaults(fn=main)


def main(a) -> int:
    from hil.diagnose import diagnose, public, write_model

    model = load_model(a.model)
    rec = trim(read_recording(a.recording, a.format, model), a)
    val = read_recording(a.validate, a.format, model) if a.validate else None
    res = diagnose(rec, model, val, lag=a.lag, warmup=a.warmup)
    out_model = Path(
        a.model_out
        or (
            Path(a.report) / "augmented_model.toml"
            if a.report
            else Path(a.recording).stem + "_augmented.toml"
        )
    )
    out_model.parent.mkdir(parents=True, exist_ok=True)
    doc = public(res)
    doc["augmented_model"] = str(write_model(res, out_model))
    if a.report:
        from hil.diagnose.report import write_report

        doc["report"] = [str(p) for p in write_report(res, a.report, Path(a.recording).name)]
    text = json.dumps(doc, indent=2, default=float)
    if a.json == "-":
        print(text)
    else:
        if a.json:
            Path(a.json).write_text(text)
        hf = res["how_far"]
        print(
            f"verdict: {res['verdict']} (effects: {', '.join(res['effects']) or 'none'}); held-out rms "
            f"{hf['rms_before']:.3g} m -> {hf['rms_after']:.3g} m (shrink {hf['shrink']:.0%}), noise floor "
            f"{hf['noise_floor']:.3g} m; augmented model {out_model}"
        )
    return 0

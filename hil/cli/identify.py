"""``hil identify``: classical PI identification (NNLS) of a recording."""

from __future__ import annotations

import json

from hil.cli.common import read_recording, trim, window_args
from hil.model import load_model


def add_parser(sub) -> None:
    i = sub.add_parser("identify", help="classical PI identification (non-negative least squares)")
    i.add_argument("recording", help="recording CSV, CAN log, or a data set of ../shared/data/real")
    i.add_argument("--thresholds", type=int, default=4, help="number of thresholds N")
    i.add_argument("--format", help="csv, can_log, dbo or smarthysteresis (default: by suffix and content)")
    i.add_argument("--train-fraction", type=float, default=0.7, help="the rest is held out")
    i.add_argument(
        "--model", help="model file to take amplifier, encoder (a CAN log's resolution) and controller from"
    )
    i.add_argument("--out", help="write the identified model file")
    i.add_argument("--json", action="store_true")
    window_args(i)
    i.set_defaults(fn=main)


def main(a) -> int:
    from hil.identify import identify
    from hil.model import Amplifier

    base = load_model(a.model) if a.model else None
    rec = trim(read_recording(a.recording, a.format, base), a)
    ident = identify(rec.u, rec.y, a.thresholds, train_fraction=a.train_fraction)
    summary = ident.summary()
    if a.out:
        amp = base.amplifier if base else Amplifier(float(min(0.0, rec.u.min())), float(rec.u.max()))
        model = ident.to_model(amp, base, source=str(a.recording))
        summary["model_file"] = str(model.save(a.out))
    if a.json:
        print(json.dumps(summary, indent=2))
    else:
        print(
            f"weights {summary['weights']} m/V at thresholds {summary['thresholds']} V, offset "
            f"{ident.offset:.4g} m; fit rms {ident.fit_rms:.3g} m "
            f"({summary['fit_rms_pct_of_span']:.2f} % of span), held-out rms "
            f"{ident.heldout_rms if ident.heldout_rms is None else f'{ident.heldout_rms:.3g} m'}"
        )
    return 0

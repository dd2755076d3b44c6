"""``hil convert``: a real data set (or recording) into a recording in SI units."""

from __future__ import annotations

from hil.cli.common import read_recording, trim, window_args
from hil.model import load_model


def add_parser(sub) -> None:
    c = sub.add_parser(
        "convert", help="convert a real data set or a CAN log into a recording (CSV, SI units)"
    )
    c.add_argument("input")
    c.add_argument("output")
    c.add_argument("--format", help="csv, can_log, dbo or smarthysteresis (default: by suffix and content)")
    c.add_argument("--model", help="model file whose encoder resolution scales a CAN log's counts")
    window_args(c)
    c.set_defaults(fn=main)


def main(a) -> int:
    from hil.datasets import write_recording

    rec = trim(read_recording(a.input, a.format, load_model(a.model) if a.model else None), a)
    path = write_recording(rec, a.output)
    print(f"{path}: {rec.t.size} samples, columns {', '.join(rec.columns)}")
    return 0

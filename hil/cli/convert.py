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
    c.add_argument("--force", action="store_true", help="overwrite an existing output")
    window_args(c)
    c.set_defaults(fn=main)


def main(a) -> int:
    from hil.datasets import write_recording
    from hil.files import check_outputs
    from hil.recording import sidecar_path

    side = sidecar_path(a.input)
    check_outputs(
        {"the output": a.output, "the output's sidecar": sidecar_path(a.output)},
        {"the input": a.input, "the input's sidecar": side if side.exists() else None, "--model": a.model},
        force=a.force,
    )
    rec = trim(read_recording(a.input, a.format, load_model(a.model) if a.model else None), a)
    path = write_recording(rec, a.output)
    print(f"{path}: {rec.t.size} samples, columns {', '.join(rec.columns)}")
    return 0

"""``hil convert``: a real data set (or recording) into a recording in SI units."""

from __future__ import annotations

from hil.cli.common import trim, window_args


def add_parser(sub) -> None:
    c = sub.add_parser("convert", help="convert a real data set into a recording (CSV, SI units)")
    c.add_argument("input")
    c.add_argument("output")
    c.add_argument("--force", action="store_true", help="overwrite an existing output")
    c.add_argument("--format", help="smarthysteresis or dbo (default: guessed from the name)")
    window_args(c)
    c.set_defaults(fn=main)


def main(a) -> int:
    from hil.datasets import load_dataset, write_recording
    from hil.files import check_outputs
    from hil.recording import sidecar_path

    check_outputs(
        {"the output": a.output, "the output's sidecar": sidecar_path(a.output)},
        {
            "the input": a.input,
            "the input's sidecar": side if (side := sidecar_path(a.input)).exists() else None,
        },
        force=a.force,
    )
    rec = trim(load_dataset(a.input, a.format), a)
    path = write_recording(rec, a.output)
    print(f"{path}: {rec.t.size} samples, columns {', '.join(rec.columns)}")
    return 0

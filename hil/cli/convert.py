"""``hil convert``: a real data set (or recording) into a recording in SI units."""

from __future__ import annotations

from hil.cli.common import trim, window_args


def add_parser(sub) -> None:
    c = sub.add_parser("convert", help="convert a real data set into a recording (CSV, SI units)")
    c.add_argument("input")
    c.add_argument("output")
    c.add_argument("--format", help="smarthysteresis or dbo (default: guessed from the name)")
    window_args(c)
    c.set_defaults(fn=main)


def main(a) -> int:
    from hil.datasets import load_dataset, write_recording

    rec = trim(load_dataset(a.input, a.format), a)
    path = write_recording(rec, a.output)
    print(f"{path}: {rec.t.size} samples, columns {', '.join(rec.columns)}")
    return 0

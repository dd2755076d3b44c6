"""``hil convert``: a recording, CAN log or real data set into a recording (CSV, SI units), a MATLAB
file (``.mat``) or an ASAM MDF file (``.mf4``), by the output's suffix."""

from __future__ import annotations

import argparse
from pathlib import Path

from hil import validate as V
from hil.cli.common import check_window, read_recording, window_args
from hil.model import load_model


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    c = sub.add_parser(
        "convert",
        help="convert a recording, CAN log or real data set to CSV, MATLAB (.mat) or MDF (.mf4)",
    )
    c.add_argument("input")
    c.add_argument(
        "output", type=V.path, help="OUT.csv, OUT.mat or OUT.mf4 (MDF needs the extra piezo-hil[mf4])"
    )
    c.add_argument("--format", help="csv, can_log, dbo or smarthysteresis (default: by suffix and content)")
    c.add_argument("--model", help="model file whose encoder resolution scales a CAN log's counts")
    c.add_argument("--force", action="store_true", help="overwrite an existing output")
    window_args(c)
    c.set_defaults(fn=main)


def main(a: argparse.Namespace) -> int:
    """Convert one file; the output's suffix picks the format."""
    from hil.export import WRITERS, export_recording
    from hil.files import check_outputs
    from hil.recording import sidecar_path

    out = Path(a.output)
    if out.suffix.lower() not in WRITERS:
        raise ValueError(f"{out}: unknown output format {out.suffix!r}; known: {', '.join(WRITERS)}")
    side = sidecar_path(a.input)
    outputs = {"the output": a.output}
    if out.suffix.lower() == ".csv":  # only a recording has a sidecar
        outputs["the output's sidecar"] = str(sidecar_path(a.output))
    check_outputs(
        outputs,
        {"the input": a.input, "the input's sidecar": side if side.exists() else None, "--model": a.model},
        force=a.force,
    )
    check_window(a)
    rec = read_recording(a.input, a.format, load_model(a.model) if a.model else None)
    rec = rec.window(a.t_start, a.t_end, restart=False)  # the times as they were, the window said
    path = export_recording(rec, out)
    print(f"{path}: {rec.t.size} samples, columns {', '.join(rec.columns)}")
    return 0

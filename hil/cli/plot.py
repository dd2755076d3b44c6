"""``hil plot``: recordings (CSV, CAN logs, the real data sets) as one figure, overlaid."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil import validate as V
from hil.cli.common import read_recording, trim, window_args


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    p = sub.add_parser("plot", help="plot recordings: u, y, y_ref and error over time, the loop, histogram")
    p.add_argument("recordings", nargs="+", metavar="RECORDING", help="CSV recording, CAN log or data set")
    p.add_argument("--out", type=V.path, help="image file (default: the first recording's name with .png)")
    p.add_argument("--format", help="real data set format: smarthysteresis or dbo (default: guessed)")
    p.add_argument("--force", action="store_true", help="overwrite an existing image")
    p.add_argument(
        "--xy",
        action="store_true",
        help="two recordings of one run of a stage (x, then y): their path in the plane and its "
        "distance to the reference",
    )
    window_args(p)
    p.set_defaults(fn=main)


def main(a: argparse.Namespace) -> int:
    """Draw the recordings into one image."""
    from hil.files import check_outputs
    from hil.plots import plot_recordings

    out = Path(a.out) if a.out else Path(a.recordings[0]).with_suffix(".png")
    check_outputs(
        {"--out": out}, {f"recording {i + 1}": r for i, r in enumerate(a.recordings)}, force=a.force
    )
    recs = {}
    for path in a.recordings:
        label = Path(path).name
        while label in recs:
            label += "'"
        recs[label] = trim(read_recording(path, a.format), a)
    if a.xy:
        from hil.errors import BadInput
        from hil.plots import plot_xy

        if len(recs) != 2:
            raise BadInput(f"--xy: two recordings of one run (x, then y), got {len(recs)}")
        rx, ry = recs.values()
        ax_x, ax_y = rx.meta.get("axis"), ry.meta.get("axis")
        if ax_x is not None and ax_x == ax_y:
            raise BadInput(f"--xy: both recordings are of axis {ax_x}: give two axes of one run")
        from hil.stage_run import check_one_run, trim_killed

        rx, ry = trim_killed({"x": rx, "y": ry}).values()  # a killed run: to the rows both have
        for note in rx.notes[-1:] + ry.notes[-1:]:
            if "did not finish" in note:
                print(f"note: {note}", file=sys.stderr)
        check_one_run({"first": _unnamed(rx), "second": _unnamed(ry)})  # one run's, of one length
        labels = [f"{lab} (axis {r.meta['axis']})" if "axis" in r.meta else lab for lab, r in recs.items()]
        path = plot_xy(rx, ry, out, title=" / ".join(labels), names=(ax_x or "x", ax_y or "y"))
        print(f"{path}: the path of {' and '.join(recs)}")
        return 0
    path = plot_recordings(recs, out)
    print(f"{path}: {len(recs)} recording(s)")
    return 0


def _unnamed(rec):
    """``rec`` without its sidecar's axis (its axis is checked apart): for ``check_one_run``."""
    from hil.recording import Recording

    return Recording(rec.columns, {k: v for k, v in rec.meta.items() if k != "axis"}, rec.source)

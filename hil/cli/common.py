"""Options and helpers shared by the ``hil`` subcommands."""

from __future__ import annotations

import argparse
from pathlib import Path

from hil import validate as V
from hil.bus import BusConfig


def bus_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "CAN bus (default: your python-can configuration, else the in-process virtual bus)"
    )
    g.add_argument(
        "--interface", type=V.interface, help="python-can interface, e.g. socketcan, virtual, pcan"
    )
    g.add_argument("--channel", help="channel, e.g. can0 or vcan0")
    g.add_argument("--bitrate", type=V.bitrate, help="bit rate [bit/s]")


def bus_config(a) -> BusConfig:
    return BusConfig(a.interface, a.channel, a.bitrate)


def floats(text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        return [float(x) for x in text.replace(" ", "").split(",") if x]
    except ValueError:
        raise ValueError(f"expected comma-separated numbers, got {text!r}") from None


def read_recording(path, fmt: str | None):
    """A recording (CSV or CAN log), or one of the real data sets (by ``--format`` or its name)."""
    from hil.datasets import load_dataset
    from hil.recording import load_recording

    if fmt or str(path).endswith(".dat") or "smarthysteresis" in Path(path).name.lower():
        return load_dataset(path, fmt)
    return load_recording(path)


def trim(rec, a):
    """The ``--t-start``/``--t-end`` window of a recording."""
    return rec.window(a.t_start, a.t_end)


def window_args(p) -> None:
    p.add_argument("--t-start", type=V.nonnegative, help="use the recording from this time [s]")
    p.add_argument("--t-end", type=V.positive, help="use the recording up to this time [s]")

"""``hil monitor``: a live terminal view of the bus, decoded with the DBC."""

from __future__ import annotations

import argparse
import json
import sys
import time

from hil import validate as V
from hil.cli.common import bus_args, bus_config

CLEAR = "\x1b[H\x1b[J"  # home, clear to the end: plain ANSI, fine over ssh


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    m = sub.add_parser(
        "monitor",
        help="live view of the bus: node state, voltage, position, frame rates, rejections, loop error",
        description="Listens only. The in-process virtual bus is seen inside one process; to watch "
        "another process's loop use udp_multicast, a vcan or the rig's interface.",
    )
    m.add_argument(
        "--model",
        help="model file for the encoder's metres per count (default: the default model); a stage's "
        "file: the encoder of the axis of --node-id",
    )
    m.add_argument("--interval", type=V.positive, default=0.5, help="refresh period [s]")
    m.add_argument(
        "--window", type=V.positive, default=1.0, help="span of the rates and error statistics [s]"
    )
    m.add_argument("--duration", type=V.positive, help="stop after this many seconds (default: until Ctrl-C)")
    m.add_argument(
        "--once", action="store_true", help="listen for --duration (default 1 s), print one snapshot, exit"
    )
    m.add_argument("--json", action="store_true", help="snapshots as JSON (one per line), not the view")
    m.add_argument(
        "--node-id",
        type=V.nonnegative_int,
        default=0,
        help="the node (and the axis of a stage) to watch: its frames at the DBC's ids plus 0x20 per id "
        "(default 0); other nodes' frames count as other ids",
    )
    bus_args(m)
    m.set_defaults(fn=main)


def main(a: argparse.Namespace) -> int:
    """Watch the bus until Ctrl-C, --duration or --once."""
    from hil.bus import open_bus
    from hil.model import load_model
    from hil.monitor import Monitor, one_line, render, watch

    for opt in ("interval", "window", "duration"):
        v = getattr(a, opt)
        if v is not None and not v > 0:
            raise ValueError(f"--{opt} must be positive, got {v}")
    from hil.protocol import Codec
    from hil.stage import is_stage_file, load_stage

    if is_stage_file(a.model):  # a stage's file: the encoder of the axis of --node-id
        stage = load_stage(a.model)
        by_id = {i: n for n, i in stage.node_ids.items()}
        if a.node_id not in by_id:
            raise ValueError(f"--node-id {a.node_id}: {a.model} has nodes {sorted(by_id)}")
        model = stage.axes[by_id[a.node_id]]
    else:
        model = load_model(a.model)
    cfg = bus_config(a)
    codec = Codec().for_node(a.node_id)  # a node id the contract lacks: refused by name
    mon = Monitor(codec=codec, resolution=model.encoder.resolution, window=a.window)
    screen = sys.stdout.isatty() and not a.json and not a.once
    duration = a.duration if a.duration is not None else (1.0 if a.once else None)

    def show(snap: dict) -> None:
        if a.json:
            print(json.dumps(snap), flush=True)
        elif screen:
            sys.stdout.write(CLEAR + "\n".join(render(snap)) + f"\n\n{cfg.describe()}   Ctrl-C quits\n")
            sys.stdout.flush()
        elif a.once:
            print("\n".join(render(snap)), flush=True)
        else:
            print(one_line(snap), flush=True)

    bus = open_bus(cfg)  # a bus that fails to open is the one line
    t0 = time.monotonic()
    try:
        where = cfg.checked().describe()
        inproc = " (in-process: only this process's frames reach it)" if cfg.is_virtual else ""
        print(f"hil monitor: bus {where}{inproc}", file=sys.stderr)
        watch(bus, mon, show, interval=a.interval, duration=duration, once=a.once)
    finally:
        bus.shutdown()
    if not mon.frames:  # an empty view is no news that all is well
        print(
            f"hil monitor: nothing heard on {where} in {time.monotonic() - t0:.1f} s: no node and no "
            "loop there (another --interface or --channel?"
            + (" the in-process virtual bus never carries another process's frames" if cfg.is_virtual else "")
            + ")",
            file=sys.stderr,
        )
        return 1
    return 0

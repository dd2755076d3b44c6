"""``hil sim``: the simulated piezo node on a bus, on its own clock."""

from __future__ import annotations

import sys

from hil import validate as V
from hil.cli.common import bus_args, bus_config
from hil.model import load_model


def add_parser(sub) -> None:
    s = sub.add_parser("sim", help="run the simulated piezo node on a bus, on its own clock")
    s.add_argument("--model", help="actuator model file (TOML)")
    s.add_argument("--rate", type=V.rate, default=1000.0, help="node tick rate [Hz]")
    s.add_argument("--duration", type=V.seconds, help="stop after this many seconds (default: Ctrl-C)")
    s.add_argument("--fault", help="fault injection, e.g. drop=0.01,silent_at=5")
    bus_args(s)
    s.set_defaults(fn=main)


def main(a) -> int:
    import threading

    from firmware_sim.faults import FaultConfig
    from firmware_sim.node import PiezoNode
    from hil.bus import open_bus
    from hil.errors import Interrupted

    model = load_model(a.model)
    cfg = bus_config(a)
    top = V.max_realtime_rate(cfg.resolved().bitrate)
    if a.rate > top:
        raise V.BadInput(f"--rate {a.rate:g} Hz is more than the bus carries (at most {top:.0f} Hz)")
    faults = FaultConfig.parse(a.fault) if a.fault else None
    bus = open_bus(cfg)
    node = PiezoNode(model, bus, 1.0 / a.rate, faults=faults)
    print(f"piezo node simulator on {cfg.describe()} at {a.rate:g} Hz (Ctrl-C stops)", file=sys.stderr)
    try:
        node.run_realtime(threading.Event(), duration=a.duration)
    except (KeyboardInterrupt, Interrupted):  # Ctrl-C, SIGTERM, SIGHUP: the way to stop it
        pass
    finally:
        bus.shutdown()
    return 0

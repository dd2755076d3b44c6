"""``hil sim``: the simulated piezo node on a bus, on its own clock."""

from __future__ import annotations

import sys

from hil.cli.common import bus_args, bus_config
from hil.model import load_model


def add_parser(sub) -> None:
    s = sub.add_parser("sim", help="run the simulated piezo node on a bus, on its own clock")
    s.add_argument("--model", help="actuator model file (TOML)")
    s.add_argument("--rate", type=float, default=1000.0, help="node tick rate [Hz]")
    s.add_argument("--duration", type=float, help="stop after this many seconds")
    s.add_argument("--fault", help="fault injection, e.g. drop=0.01,silent_at=5")
    s.add_argument("--log", help="the node's CAN traffic, both ways, in any python-can format (.blf, ...)")
    bus_args(s)
    s.set_defaults(fn=main)


def main(a) -> int:
    import threading

    from firmware_sim.faults import FaultConfig
    from firmware_sim.node import PiezoNode
    from hil.bus import open_bus
    from hil.canlog import CanLog, LoggedBus

    model = load_model(a.model)
    cfg = bus_config(a)
    faults = FaultConfig.parse(a.fault) if a.fault else None
    log = CanLog(a.log) if a.log else None
    print(f"hil sim: bus {cfg.checked().describe()}: piezo node simulator at {a.rate:g} Hz", file=sys.stderr)
    bus = open_bus(cfg)
    if log is not None:
        bus = LoggedBus(bus, log)
    node = PiezoNode(model, bus, 1.0 / a.rate, faults=faults)
    try:
        node.run_realtime(threading.Event(), duration=a.duration)
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    return 0

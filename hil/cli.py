"""The ``hil`` command: ``demo``, ``run``, ``sim`` (see ``hil COMMAND --help``)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hil.bus import BusConfig, BusError
from hil.loop import LoopError
from hil.model import ModelFileError, load_model
from hil.protocol import ProtocolError
from hil.recording import RecordingError

BAD_INPUT = (ModelFileError, RecordingError, ProtocolError, ValueError, FileNotFoundError)


def _bus_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "CAN bus (default: your python-can configuration, else the in-process virtual bus)"
    )
    g.add_argument("--interface", help="python-can interface, e.g. socketcan, virtual, pcan")
    g.add_argument("--channel", help="channel, e.g. can0 or vcan0")
    g.add_argument("--bitrate", type=int, help="bit rate [bit/s]")


def _bus(a) -> BusConfig:
    return BusConfig(a.interface, a.channel, a.bitrate)


def cmd_run(a) -> int:
    from firmware_sim.faults import FaultConfig
    from hil import trajectories
    from hil.experiment import Experiment, run

    model = load_model(a.model)
    sim_model = load_model(a.sim_model) if a.sim_model else None
    rate = a.rate or model.controller.rate
    traj = trajectories.by_name(a.trajectory, model, a.duration)
    exp = Experiment(
        model,
        traj,
        rate=rate,
        duration=a.duration,
        use_feedforward=not a.no_ff,
        bus=_bus(a),
        sim_model=sim_model,
        record=a.record,
        log=a.log,
        faults=FaultConfig.parse(a.fault) if a.fault else None,
        realtime=True if a.realtime else None,
        meta={"command": " ".join(sys.argv)},
    )
    res = run(exp, raise_errors=False)
    stats = res.stats.as_dict()
    if a.json:
        print(json.dumps({**stats, "record": str(res.record) if res.record else None}, indent=2))
    else:
        print(
            f"{stats['ticks']} ticks at {stats['rate_hz']:.1f} Hz, missed {stats['missed_pct']:.2f} %, "
            f"max |e| {stats['max_abs_error_m'] * 1e9:.2f} nm, rms {stats['rms_error_m'] * 1e9:.2f} nm"
            + (f"; recording {res.record}" if res.record else "")
        )
    if res.error is not None:
        print(f"hil run: stopped: {res.error}", file=sys.stderr)
        return 1
    return 0


def cmd_sim(a) -> int:
    import threading

    from firmware_sim.faults import FaultConfig
    from firmware_sim.node import PiezoNode
    from hil.bus import open_bus

    model = load_model(a.model)
    cfg = _bus(a)
    bus = open_bus(cfg)
    node = PiezoNode(model, bus, 1.0 / a.rate, faults=FaultConfig.parse(a.fault) if a.fault else None)
    print(f"piezo node simulator on {cfg.describe()} at {a.rate:g} Hz (Ctrl-C stops)", file=sys.stderr)
    try:
        node.run_realtime(threading.Event(), duration=a.duration)
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    return 0


def cmd_demo(a) -> int:
    from hil.demo import demo

    demo(Path(a.out), seconds=a.seconds)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hil", description="Hysteresis-compensated piezo actuators over CAN")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="the whole story on the simulator, no hardware needed")
    d.add_argument("--out", default="hil-demo-output", help="folder for the plots and recordings")
    d.add_argument("--seconds", type=float, default=4.0, help="length of each real-time run [s]")
    d.set_defaults(fn=cmd_demo)

    r = sub.add_parser("run", help="run feedforward plus feedback over CAN")
    r.add_argument("--model", help="host model file (TOML); default: the packaged default model")
    r.add_argument("--trajectory", default="triangle", help="triangle, staircase, step or FILE.csv")
    r.add_argument("--duration", type=float, default=4.0, help="[s]")
    r.add_argument("--rate", type=float, help="loop rate [Hz] (default: the model's controller rate)")
    r.add_argument("--no-ff", action="store_true", help="feedback only")
    r.add_argument("--record", default="run.csv", help="recording (CSV, with a JSON sidecar)")
    r.add_argument("--log", help="raw CAN log (.blf, .asc or .log)")
    r.add_argument("--sim-model", help="simulated actuator on the virtual bus (default: --model)")
    r.add_argument("--fault", help="fault injection on the simulated node, e.g. drop=0.01,delay=0.002")
    r.add_argument("--realtime", action="store_true", help="real-time clock also on the virtual bus")
    r.add_argument("--json", action="store_true", help="print the statistics as JSON")
    _bus_args(r)
    r.set_defaults(fn=cmd_run)

    s = sub.add_parser("sim", help="run the simulated piezo node on a bus, on its own clock")
    s.add_argument("--model", help="actuator model file (TOML)")
    s.add_argument("--rate", type=float, default=1000.0, help="node tick rate [Hz]")
    s.add_argument("--duration", type=float, help="stop after this many seconds")
    s.add_argument("--fault", help="fault injection, e.g. drop=0.01,silent_at=5")
    _bus_args(s)
    s.set_defaults(fn=cmd_sim)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    try:
        return a.fn(a)
    except BAD_INPUT as exc:
        print(f"hil {a.command}: error: {exc}", file=sys.stderr)
        return 2
    except (BusError, LoopError) as exc:
        print(f"hil {a.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"hil {a.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""``hil sim``: the simulated piezo node on a bus, answering each command (dbc/README.md)."""

from __future__ import annotations

import signal
import sys

from hil import validate as V
from hil.cli.common import bus_args, bus_config, rt_args
from hil.model import load_model
from hil.protocol import AXES


def add_parser(sub) -> None:
    s = sub.add_parser("sim", help="run the simulated piezo node on a bus, answering each command")
    s.add_argument("--model", help="actuator model file (TOML)")
    s.add_argument(
        "--rate",
        type=V.rate,
        default=4000.0,
        help="the fastest loop rate the node answers [Hz], advertised as MinCyclePeriod (default 4000)",
    )
    s.add_argument("--duration", type=V.seconds, help="stop after this many seconds (default: Ctrl-C)")
    s.add_argument("--fault", help="fault injection, e.g. drop=0.01,silent_at=5")
    s.add_argument(
        "--watchdog",
        type=V.watchdog,
        default=0.05,
        help="the node's watchdog [s]: no accepted command for this long disables the output and "
        "latches WATCHDOG (default 0.05, the contract's; a longer one only to emulate another node)",
    )
    s.add_argument("--seed", type=V.nonnegative_int, default=0, help="encoder noise seed")
    s.add_argument(
        "--node-id",
        type=V.nonnegative_int,
        help="the node id (0 to 3; its frames at the DBC's ids plus 0x20 per id; default 0); with a "
        "stage's model file: run only the axis of that node",
    )
    s.add_argument("--axis", help="the axis this node says it drives in its NodeInfo (x, y, z, ...)")
    s.add_argument(
        "--axes",
        help="with a stage's model file: the axes to simulate, e.g. x,y (default: all of its axes)",
    )
    s.add_argument(
        "--log", type=V.path, help="the node's CAN traffic, both ways, in any python-can format (.blf, ...)"
    )
    s.add_argument("--force", action="store_true", help="overwrite an existing --log file")
    rt_args(s)
    bus_args(s)
    s.set_defaults(fn=main)


def main(a) -> int:
    import gc
    import threading

    from firmware_sim.faults import FaultConfig
    from firmware_sim.node import PiezoNode
    from hil.bus import open_bus
    from hil.canlog import CanLog, LoggedBus, check_log_path
    from hil.clocks import check_rt_priority, rt_priority
    from hil.errors import Interrupted
    from hil.files import check_outputs
    from hil.protocol import Codec
    from hil.stage import is_stage_file
    from hil.validate import MIN_RATE_HZ

    if not a.rate >= MIN_RATE_HZ:
        raise ValueError(
            f"--rate must be at least {MIN_RATE_HZ:g} Hz (the slowest loop a host runs), got {a.rate}"
        )
    if a.log:
        check_log_path(a.log)
    if is_stage_file(a.model):
        return _serve_stage(a)
    if a.axes:
        raise ValueError(f"--axes {a.axes}: needs a stage's model file ([axis.x], [axis.y], ...)")
    if a.axis is not None and a.axis not in AXES:
        raise ValueError(f"--axis {a.axis!r}: one of {', '.join(AXES)}")
    if a.node_id is not None and not 0 <= a.node_id < 4:
        raise ValueError(f"--node-id {a.node_id}: the contract's node ids are 0 to 3")
    model = load_model(a.model)
    faults = FaultConfig.parse(a.fault) if a.fault else None
    check_rt_priority(a.rt_priority)  # refused before the bus opens
    check_outputs({"--log": a.log}, {"--model": a.model}, force=a.force)  # as hil run: before the bus
    cfg = bus_config(a)
    log = CanLog(a.log, channel=cfg.resolved().channel) if a.log else None
    codec = Codec().for_node(a.node_id or 0)
    bus = open_bus(cfg, can_filters=PiezoNode.receive_filters(codec))
    if log is not None:
        bus = LoggedBus(bus, log)  # type: ignore[assignment]  # a BusABC in all but name
    node = PiezoNode(
        model,
        bus,
        codec=codec,
        faults=faults,
        seed=a.seed,
        min_period=1.0 / a.rate,
        watchdog=a.watchdog,
        node_id=a.node_id or 0,
        axis=a.axis,
    )
    stop = threading.Event()
    why = ["completed --duration"] if a.duration is not None else ["stopped"]

    def _stop(signum, frame):
        why[0] = "stopped by SIGTERM"
        stop.set()

    old = signal.signal(signal.SIGTERM, _stop)
    # printed once the bus is open: a script starting the node waits for this line
    print(
        f"hil sim: bus {cfg.describe()}: piezo node simulator"
        + (f" (node {a.node_id}" + (f", axis {a.axis})" if a.axis else ")") if a.node_id else "")
        + (f" (axis {a.axis})" if a.axis and not a.node_id else "")
        + " answering loops up to "
        f"{a.rate:g} Hz, watchdog {a.watchdog * 1e3:g} ms (Ctrl-C stops)",
        file=sys.stderr,
        flush=True,
    )
    try:
        gc.collect()
        gc.freeze()  # the start-up's objects are never scanned again: short collections while serving
        with rt_priority(a.rt_priority):
            node.serve(stop, duration=a.duration)
    except KeyboardInterrupt:  # Ctrl-C: the way to stop it
        why[0] = "stopped by Ctrl-C"
    except Interrupted as exc:  # SIGHUP
        why[0] = str(exc).split(";")[0]
    finally:
        signal.signal(signal.SIGTERM, old)
        bus.shutdown()
    # what the node saw, for the operator who stopped it
    print(
        f"hil sim: {why[0]}: {node.commands} commands applied, {node.rejected} rejected, "
        f"{node.bus_errors} bus errors",
        file=sys.stderr,
        flush=True,
    )
    return 0


def _serve_stage(a) -> int:
    """The nodes of a stage's model file (or those of ``--axes`` / ``--node-id``), coupled, on the
    wall clock: one thread serving every node on one bus, until Ctrl-C, SIGTERM or --duration."""
    import gc
    import threading

    import numpy as np

    from firmware_sim.node import PiezoNode
    from firmware_sim.stage import StageSim
    from hil.bus import open_bus
    from hil.clocks import check_rt_priority, rt_priority
    from hil.errors import BadInput, Interrupted
    from hil.protocol import Codec
    from hil.stage import Stage, load_stage

    if a.log:
        raise BadInput(
            f"--log: the CAN log of one node's simulator; {a.model} is a stage's (log with hil run --log)"
        )
    if a.fault:
        raise BadInput(f"--fault: faults are injected into one node's simulator; {a.model} is a stage's")
    if a.axis:
        raise BadInput(f"--axis: for one node; a stage's nodes take their axes from {a.model}")
    stage = load_stage(a.model)
    names = stage.names
    if a.axes is not None and a.node_id is not None:
        raise BadInput("--axes and --node-id: give one (the axes to serve, or the node of one)")
    if a.axes is not None:
        names = [x.strip() for x in a.axes.split(",")]
        unknown = [x for x in names if x not in stage.axes]
        if unknown or not names or len(set(names)) != len(names):
            raise BadInput(
                f"--axes {a.axes!r}: each of {a.model}'s axes ({', '.join(stage.axes)}) at most once"
            )
    if a.node_id is not None:
        by_id = {i: n for n, i in stage.node_ids.items()}
        if a.node_id not in by_id:
            raise BadInput(f"--node-id {a.node_id}: {a.model} has nodes {sorted(by_id)}")
        names = [by_id[a.node_id]]
    idx = [stage.names.index(n) for n in names]
    rest = [j for j in range(len(stage.names)) if j not in idx]
    lost = bool(rest) and bool(
        np.any(stage.coupling[np.ix_(idx, rest)]) or np.any(stage.coupling[np.ix_(rest, idx)])
    )
    sub = Stage(
        {n: stage.axes[n] for n in names},
        {n: stage.node_ids[n] for n in names},
        stage.coupling[np.ix_(idx, idx)],
        stage.source,
    )
    check_rt_priority(a.rt_priority)  # refused before the bus opens
    cfg = bus_config(a)
    codec = Codec()
    # one bus for every node, its filters their commands: one thread reads it once and hands
    # each command to its node (``StageSim.serve``)
    filters = [f for n in names for f in PiezoNode.receive_filters(codec.for_node(sub.node_ids[n]))]
    shared = open_bus(cfg, can_filters=filters)
    buses = [shared]
    sim = StageSim(
        sub,
        [shared] * len(names),
        codec=codec,
        seed=a.seed,
        min_period=1.0 / a.rate,
        watchdog=a.watchdog,
        bus=shared,
    )
    stop = threading.Event()

    def _stop(signum, frame):
        stop.set()

    old = signal.signal(signal.SIGTERM, _stop)
    print(
        f"hil sim: bus {cfg.describe()}: a stage of {len(names)} nodes ("
        + ", ".join(f"axis {n} node {sub.node_ids[n]}" for n in names)
        + f") answering loops up to {a.rate:g} Hz, watchdog {a.watchdog * 1e3:g} ms (Ctrl-C stops)"
        + (
            "; the coupling with the axes served elsewhere is NOT simulated (one process couples "
            "only the axes it serves)"
            if lost
            else ""
        ),
        file=sys.stderr,
        flush=True,
    )
    try:
        gc.collect()
        gc.freeze()  # as one node: short collections while serving
        with rt_priority(a.rt_priority):  # the thread that serves every node
            sim.serve(stop, duration=a.duration)
    except (KeyboardInterrupt, Interrupted):  # Ctrl-C (or SIGHUP): the way to stop it, as one node
        pass
    finally:
        signal.signal(signal.SIGTERM, old)
        for b in buses:
            b.shutdown()
    print(
        "hil sim: "
        + ", ".join(
            f"axis {n}: {nd.commands} commands applied, {nd.rejected} rejected"
            for n, nd in zip(names, sim.nodes, strict=True)
        ),
        file=sys.stderr,
        flush=True,
    )
    return 0

"""One closed-loop run of a stage of several axes, wired up (``hil.experiment`` for one axis).

Each axis gets its bus object (filtered to its node's identifiers), its feedforward (the model's
inverse, the stage's coupling inverted across the axes unless ``decouple`` is off), its feedback
and its recording (``NAME_AXIS.csv``, each a recording of the one-axis format, so every tool reads
it). On the virtual bus the stage is simulated in this process (``firmware_sim.stage``), lock-step
by default.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import can
import numpy as np

from hil.bus import BusConfig, Demux, open_bus
from hil.canlog import CanLog
from hil.clocks import Clock, LockStepClock, RealTimeClock
from hil.control import Feedback, NoFeedforward
from hil.errors import BadInput
from hil.experiment import make_feedforward
from hil.loop import check_stale_ticks, node_filters
from hil.protocol import Codec
from hil.recording import Recording, RecordingWriter
from hil.safety import RAIL_SHARE, Watchdog, error_bound, rail_share
from hil.stage import Stage
from hil.stage_loop import StageLoop, check_bus_load
from hil.stats import LoopStats
from hil.trajectories import Trajectory


@dataclass
class StageRun:
    """What to run on a stage: ``trajectories`` per axis name (an axis without one holds 0)."""

    stage: Stage
    trajectories: dict[str, Trajectory]
    rate: float | None = None  # default: the axes' [controller] rate
    duration: float | None = None
    bus: BusConfig = field(default_factory=BusConfig)
    sim_stage: Stage | None = None  # the simulated stage (default: ``stage``), virtual bus only
    realtime: bool | None = None  # default: lock-step on the virtual bus, real time otherwise
    record: str | Path | None = None  # NAME.csv: one recording per axis, NAME_AXIS.csv
    log: str | Path | None = None
    seed: int = 0
    stale_ticks: int | None = None
    rail_share: float | None = RAIL_SHARE  # hil.safety.Watchdog's; None: off (saturation on purpose)
    rt_priority: int | None = None  # real time: the loop's thread runs SCHED_FIFO at this priority
    use_feedforward: bool = True
    decouple: bool = True  # the coupling's inverse in the feedforward
    faults: dict = field(default_factory=dict)  # axis -> firmware_sim.faults.FaultConfig (virtual bus)
    # given per axis (a tuning's trial): the feedforward, the feedback's controller and the
    # recording's path; an axis with a trajectory and no feedforward given gets its model's inverse
    feedforwards: dict = field(default_factory=dict)
    controllers: dict = field(default_factory=dict)
    records: dict = field(default_factory=dict)
    sim_version: int | None = None  # the simulated nodes' ProtocolVersion (default: the DBC's)
    meta: dict = field(default_factory=dict)


@dataclass
class StageResult:
    stats: LoopStats
    records: dict[str, Path]
    errors: dict[str, np.ndarray]
    error: BaseException | None = None
    nodes: list = field(default_factory=list)  # the simulated nodes (virtual bus), after the run


def axis_record_path(record: str | Path, axis: str) -> Path:
    """``NAME.csv`` -> ``NAME_AXIS.csv``: each axis's recording."""
    p = Path(record)
    return p.with_name(f"{p.stem}_{axis}{p.suffix or '.csv'}")


def check_one_run(recordings: dict[str, Recording]) -> None:
    """Refuse (``BadInput``) recordings that are not every axis of one run: a sidecar naming
    another axis than the one it is read for, or runs that differ (their command, their ticks),
    or recordings of different lengths (a coupling or a path from two runs would be made up)."""
    seen: dict[str, tuple[str, Any]] = {}
    for ax, rec in recordings.items():
        said = rec.meta.get("axis")
        if said is not None and said != ax:
            raise BadInput(f"{rec.source}: the recording of axis {said}, read as axis {ax}")
        for key in ("run_id", "command", "stage_experiment"):
            v = rec.meta.get(key)
            if v is None:
                continue
            if key in seen and seen[key][1] != v:
                raise BadInput(
                    f"{rec.source} and {seen[key][0]} are of different runs (their {key}s differ): "
                    "a stage's recordings must be one run's"
                )
            seen.setdefault(key, (rec.source, v))
    sizes = {rec.source: rec.u.size for rec in recordings.values()}
    if len(set(sizes.values())) > 1:
        raise BadInput(f"the recordings differ in length ({sizes}): not every axis of one run")


# a killed run's axes' recordings may end this many rows apart (the tick being written)
KILLED_ROWS_APART = 1


def load_stage_recordings(record: str | Path, stage: Stage) -> dict[str, Recording]:
    """The recordings ``NAME_AXIS.csv`` of every axis of ``stage`` that ``hil run --record NAME.csv``
    wrote, checked to be one run's (``check_one_run``)."""
    from hil.formats import load_recording

    paths = {ax: axis_record_path(record, ax) for ax in stage.names}
    for ax, p in paths.items():
        if not p.exists():
            raise BadInput(f"{record}: no recording of axis {ax} ({p}; hil run --record {record} writes it)")
    recs = trim_killed({ax: load_recording(p) for ax, p in paths.items()})
    check_one_run(recs)
    return recs


def trim_killed(recordings: dict[str, Recording]) -> dict[str, Recording]:
    """A run killed mid-tick (a sidecar says ``finished: false``) writes its axes' rows one after
    the other, so the last tick's row of some axes may be missing: each read to the rows every
    axis has, with a note. Anything else is returned as it is (``check_one_run`` judges it)."""
    sizes = {k: rec.u.size for k, rec in recordings.items()}
    n = min(sizes.values(), default=0)
    killed = any(rec.meta.get("finished") is False for rec in recordings.values())
    if not killed or max(sizes.values(), default=0) - n > KILLED_ROWS_APART:
        return recordings
    out = {}
    for k, rec in recordings.items():
        if rec.u.size > n:
            cut = rec.slice(0, n)
            cut.notes = [
                *rec.notes,
                f"{rec.source}: the run did not finish (killed?): read to the {n} rows every axis "
                f"has ({rec.u.size - n} more here)",
            ]
            rec = cut
        out[k] = rec
    return out


def decoupled_reach_problem(stage: Stage, refs: dict[str, np.ndarray], dt: float) -> str | None:
    """Why the stage's feedforward, decoupled (``(I + C)^-1`` of each axis's PI inverse of its
    reference), would leave an axis's amplifier range, or ``None``: the coupling's inverse asks an
    axis for the other axes' shares with the opposite sign (a unipolar axis below 0 V)."""
    from hil.hysteresis import InverseFeedforward

    names = stage.names
    if not np.any(stage.coupling):
        return None
    n = max(r.size for r in refs.values())
    U = np.zeros((n, len(names)))
    for i, a in enumerate(names):
        m = stage.axes[a]
        r = refs.get(a)
        if r is None or not r.size:
            continue
        try:
            U[: r.size, i] = InverseFeedforward(m.thresholds, m.weights).run(r)
        except ValueError:
            return None  # no inverse: the one-axis reach check speaks for it
    V = U @ stage.decoupling().T
    for i, a in enumerate(names):
        lo, hi = stage.axes[a].voltage_range()
        tol = 1e-9 * (hi - lo)
        out = np.flatnonzero((V[:, i] < lo - tol) | (V[:, i] > hi + tol))
        if out.size:
            k = int(out[0])
            return (
                f"axis {a}: with the coupling compensated its feedforward needs {V[k, i]:.4g} V at "
                f"t={k * dt:.4g} s ({out.size} of {n} ticks outside [{lo:g}, {hi:g}] V): the other axes' "
                "shares, inverted, take it beyond its range"
            )
    return None


def run_stage(sr: StageRun, raise_errors: bool = True) -> StageResult:
    """Run every axis of ``sr.stage`` in one loop; every node ends at 0 V and disabled."""
    from dataclasses import replace

    from firmware_sim.stage import StageSim

    stage = sr.stage
    names = stage.names
    models = [
        replace(stage.axes[n], controller=sr.controllers[n]) if n in sr.controllers else stage.axes[n]
        for n in names
    ]
    rate = sr.rate or models[0].controller.rate
    dt = 1.0 / rate
    check_stale_ticks(sr.stale_ticks, dt)
    unknown = set(sr.trajectories) - set(names)
    if unknown:
        raise BadInput(
            f"trajectories for axes the stage lacks: {', '.join(sorted(unknown))} (axes: {', '.join(names)})"
        )
    if not sr.trajectories:
        raise BadInput("a stage run needs a trajectory for at least one axis")
    duration = sr.duration if sr.duration is not None else max(t.duration for t in sr.trajectories.values())
    n = max(1, int(round(duration / dt)))
    refs = [sr.trajectories[a].sample(dt, duration) if a in sr.trajectories else np.zeros(n) for a in names]
    cfg = sr.bus.resolved()
    virtual = cfg.interface == "virtual"
    realtime = (not virtual) if sr.realtime is None else sr.realtime
    check_bus_load(len(names), rate, cfg.nominal_bitrate or 1e6, realtime)
    import uuid

    run_id = uuid.uuid4().hex  # in every axis's sidecar: the recordings of one run say so
    base = Codec()
    codecs = [base.for_node(stage.node_ids[a]) for a in names]
    # one bus object for the host and one for the simulated nodes, each shared through a Demux: a
    # frame is received once, whatever the number of axes
    opened = []
    sim = None
    canlog: CanLog | None = None
    recorders: list = []
    try:
        filters = [f for c in codecs for f in node_filters(c)]
        host = open_bus(cfg, can_filters=None if virtual else filters)
        opened.append(host)
        demux = Demux(host)
        # a Port is a bus in all but name (send, recv): what a node's exchange uses
        buses = [cast(can.BusABC, demux.port(f["can_id"] for f in node_filters(c))) for c in codecs]
        if virtual:
            from firmware_sim.node import PiezoNode

            node_bus = open_bus(cfg, preserve_timestamps=not realtime)
            opened.append(node_bus)
            nodes = Demux(node_bus)
            ports = [
                cast(can.BusABC, nodes.port(f["can_id"] for f in PiezoNode.receive_filters(c)))
                for c in codecs
            ]
            sim = StageSim(
                sr.sim_stage or stage,
                ports,
                dt,
                codec=base,
                seed=sr.seed,
                min_period=min(1e-4, dt),
                faults=sr.faults,
                version=sr.sim_version,
                pump=nodes.pump,
                bus=node_bus,  # served by one thread in real time: the ports are not thread-safe
            )
        clock: Clock
        if realtime:
            if sim is not None:
                sim.start()
            clock = RealTimeClock(dt, priority=sr.rt_priority)
        else:
            if sim is None:
                raise BadInput(
                    f"lock-step needs the simulated stage on the virtual bus, not {cfg.describe()}"
                )
            s = sim
            clock = LockStepClock(dt, s.step, sim_time=lambda: s.wall0 + s.now)
        ffs = [
            sr.feedforwards[a]
            if a in sr.feedforwards
            else (make_feedforward(m, dt=dt) if sr.use_feedforward else NoFeedforward())
            for a, m in zip(names, models, strict=True)
        ]
        fbs = [Feedback.from_model(m.controller, dt, "tustin") for m in models]
        coupled = bool(np.any(stage.coupling))
        decoupling = stage.decoupling() if (sr.decouple and coupled and sr.use_feedforward) else None
        canlog = CanLog(sr.log, channel=cfg.channel) if sr.log else None
        records: dict[str, Path] = {}
        for a, m, ff, c in zip(names, models, ffs, codecs, strict=True):
            if sr.record is None and a not in sr.records:
                recorders.append(None)
                continue
            path = Path(sr.records[a]) if a in sr.records else axis_record_path(sr.record, a)  # type: ignore[arg-type]
            records[a] = path
            recorders.append(
                RecordingWriter(
                    path,
                    {
                        "model": m.to_toml(),
                        "model_file": stage.source,
                        "axis": a,
                        "node_id": c.node_id,
                        "stage_axes": names,
                        "coupling": stage.coupling.tolist(),
                        "coupling_compensated": decoupling is not None,
                        "controller": m.controller.__dict__,
                        "feedforward": ff.describe(),
                        "trajectory": sr.trajectories[a].describe() if a in sr.trajectories else "hold 0",
                        "rate_hz": rate,
                        "bus": cfg.as_dict(),
                        "clock": "realtime" if realtime else "lockstep",
                        "simulated": virtual,
                        "y_lag_samples": 1,
                        "exchange": "sync",
                        "run_id": run_id,
                        **sr.meta,
                    },
                )
            )
        if realtime:  # each axis's LoopStatus at its node's ids, for hil monitor --node-id N
            from hil import loopstatus

            recorders = [
                loopstatus.LoopStatusPublisher(bus, c, dt, r, canlog) if loopstatus.available(c) else r
                for bus, c, r in zip(buses, codecs, recorders, strict=True)
            ]
        loop = StageLoop(
            buses,
            clock,
            refs,
            ffs,
            fbs,
            names=names,
            codecs=codecs,
            ranges=[(m.amplifier.v_min, m.amplifier.v_max) for m in models],
            resolutions=[m.encoder.resolution for m in models],
            recorders=recorders,
            canlog=canlog,
            stale_ticks=sr.stale_ticks,
            bitrate=cfg.nominal_bitrate or 1e6,
            watchdogs=[
                Watchdog(
                    dt, error_bound(m, r), rail_share=rail_share(m, r, dt, sr.rail_share), where=f"axis {a}: "
                )
                for a, m, r in zip(names, models, refs, strict=True)
            ],
            bus_name=cfg.describe(),
            decoupling=decoupling,
            pump=demux.pump,
        )
        error = None
        try:
            loop.run()
        except Exception as exc:  # noqa: BLE001 - reported with the stats
            error = exc
            if raise_errors:
                raise
        return StageResult(loop.stats, records, dict(loop.axis_errors), error, sim.nodes if sim else [])
    finally:
        if canlog is not None:
            canlog.close()
        if sim is not None and realtime:
            sim.stop()
        for bus in opened:
            bus.shutdown()

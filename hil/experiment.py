"""One closed-loop experiment, wired up: bus, (simulated) node, feedforward, feedback, recording.

This is where configuration meets the seams: the bus comes from ``BusConfig``; when it is the
in-process virtual bus a simulated node (``firmware_sim``, public API only) is attached to it;
the clock is lock-step with the simulator or real time otherwise.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil import loopstatus
from hil.bus import BusConfig, open_bus
from hil.canlog import CanLog
from hil.control import Feedback, HysteresisFeedforward, NoFeedforward
from hil.errors import BadInput, ModelFileError
from hil.loop import Clock, HilLoop, LockStepClock, LoopStats, RealTimeClock, node_filters
from hil.model import Model
from hil.protocol import Codec
from hil.recording import RecordingWriter
from hil.safety import RAIL_SHARE, ScaleCheck, Watchdog, error_bound, rail_share
from hil.seams import Feedforward, Recorder
from hil.trajectories import Trajectory

LOG = logging.getLogger(__name__)


@dataclass
class Experiment:
    """What to run: ``model`` is the host's model (feedforward, controller, encoder scale);
    ``sim_model`` the simulated actuator (default: ``model``), used only on the virtual bus."""

    model: Model
    trajectory: Trajectory
    rate: float = 1000.0
    duration: float | None = None
    feedforward: Feedforward | None = None  # default: hysteresis inverse of ``model``
    use_feedforward: bool = True
    bus: BusConfig = field(default_factory=BusConfig)
    sim_model: Model | None = None
    realtime: bool | None = None  # default: lock-step on the virtual bus, real time otherwise
    record: str | Path | None = None
    log: str | Path | None = None
    faults: Any = None  # firmware_sim.faults.FaultConfig, on the virtual bus only
    seed: int = 0
    stale_ticks: int | None = None  # default: the ticks in 10 ms, at least 5 (hil.loop)
    discretisation: str = "tustin"
    node_thread: bool = False  # real time on the virtual bus: node on its own thread and clock
    publish_status: bool | None = None  # LoopStatus frames for monitors; default: in real time only
    rt_priority: int | None = None  # real time: the loop's thread runs SCHED_FIFO at this priority
    # stop on an encoder scale the first commands' response refutes (hil.safety.ScaleCheck); only
    # with the feedforward, whose weights are then trusted (feedback alone: e.g. identification)
    check_scale: bool = True
    # stop when the command is at the amplifier's limits in more than this share of a short window
    # (hil.safety.Watchdog, ``Saturated``); None: off (a reference beyond reach run on purpose)
    rail_share: float | None = RAIL_SHARE
    # the augmented feedforward's parts (hil.compensation.PARTS) for a model with [effects.*];
    # None: all of them; ("hysteresis",): the PI inverse alone, as for a model without effects
    ff_parts: tuple[str, ...] | None = None
    # [s]: the tracking-error figures start here (``hil run --demag``: the prefix's decaying sine
    # is no part of the trajectory the run is judged on; it is recorded all the same)
    score_from: float = 0.0
    meta: dict = field(default_factory=dict)

    def is_realtime(self) -> bool:
        """Real time (the wall clock) or lock-step, as ``run`` will run it."""
        virtual = self.bus.resolved().interface == "virtual"
        return (not virtual) if self.realtime is None else self.realtime

    def publishes_status(self) -> bool:
        """Whether the run sends LoopStatus frames (what the bus carries, for its load)."""
        return self.is_realtime() if self.publish_status is None else self.publish_status


@dataclass
class Result:
    """What ``run`` hands back: the statistics, the recording's path, the error that stopped the
    run (``None`` when it completed), the tick times [s] and reference [m], the simulated node."""

    stats: LoopStats
    record: Path | None
    error: Exception | None
    t: np.ndarray
    y_ref: np.ndarray
    node: object | None = None  # the simulated node after the run (None on a real bus)
    e: np.ndarray | None = None  # tracking error [m] per tick (NaN for missed ticks)


def make_feedforward(
    model: Model, method: str = "exact", *, dt: float | None = None, parts: tuple[str, ...] | None = None
) -> Feedforward:
    """The hysteresis inverse of ``model`` within its amplifier's range; for a model with
    ``[effects.*]`` (an augmented model, as ``hil diagnose`` writes it) and a period ``dt`` [s],
    the augmented feedforward of ``parts`` (``hil.compensation``), unless ``parts`` is the PI alone."""
    a = model.amplifier
    if model.effects and dt is not None and method == "exact" and tuple(parts or ()) != ("hysteresis",):
        from hil.compensation import AugmentedFeedforward, NotInvertible

        try:
            return AugmentedFeedforward(model, dt, parts=parts)
        except NotInvertible as exc:  # name the model file, as every other model error does
            raise NotInvertible(f"{model.source}: {exc}") from None
    try:
        return HysteresisFeedforward(model.thresholds, model.weights, a.v_min, a.v_max, method)
    except ValueError as exc:  # Theorem 6 cannot invert it: name the model file
        raise ModelFileError(f"{model.source}: [hysteresis] {exc}") from None


def run(exp: Experiment, raise_errors: bool = True) -> Result:
    """Run one experiment; the output ends at 0 V and disabled whatever happens."""
    from firmware_sim.faults import FaultConfig
    from firmware_sim.node import PiezoNode
    from hil.loop import check_stale_ticks
    from hil.model import check_effects_at_rate

    model = exp.model
    dt = 1.0 / exp.rate
    check_stale_ticks(exp.stale_ticks, dt)  # before a bus or a file is opened
    for m in (model, exp.sim_model or model):  # a rate other than the model's own: what it cannot run
        if m.controller.rate != exp.rate:
            check_effects_at_rate(m.source, m.effects, exp.rate, "the run's")
    duration = exp.trajectory.duration if exp.duration is None else exp.duration
    ref = exp.trajectory.sample(dt, duration)
    cfg = exp.bus.resolved()
    virtual = cfg.interface == "virtual"
    codec = Codec()
    # receive filters for the node's frames (the virtual bus hands no one their own frames back)
    host_bus = open_bus(cfg, can_filters=None if virtual else node_filters(codec))
    node_bus = node = None
    canlog: CanLog | None = None
    realtime = exp.is_realtime()
    try:
        if virtual:
            # lock-step: the node's frames carry its simulated time; in real time the bus stamps
            # them as they are sent, on the host's wall clock (a node stepped once per tick keeps
            # a simulated clock that starts at its creation: a CAN log's two directions 0.1 s
            # apart, read back as a clock that jumps back)
            node_bus = open_bus(cfg, preserve_timestamps=not realtime)
            node = PiezoNode(
                exp.sim_model or model,
                node_bus,
                dt,
                codec=codec,
                faults=exp.faults or FaultConfig(),
                seed=exp.seed,
                min_period=min(1e-4, dt),
            )
            if exp.node_thread and realtime:
                node.start()
        clock: Clock
        if realtime:
            on_tick = node.step if (node is not None and not exp.node_thread) else None
            clock = RealTimeClock(dt, on_tick=on_tick, priority=exp.rt_priority)
        else:
            if node is None:
                raise BadInput(f"lock-step needs the simulated node on the virtual bus, not {cfg.describe()}")
            sim_node = node
            clock = LockStepClock(dt, node.step, sim_time=lambda: sim_node.wall0 + sim_node.now)
        ff = (
            (exp.feedforward or make_feedforward(model, dt=dt, parts=exp.ff_parts))
            if exp.use_feedforward
            else NoFeedforward()
        )
        fb = Feedback.from_model(model.controller, dt, exp.discretisation)
        # the CAN log first: if it cannot be opened, no recording is left half begun
        canlog = CanLog(exp.log, channel=cfg.channel) if exp.log else None
        recorder: Recorder | None = None
        if exp.record is not None:
            recorder = RecordingWriter(
                exp.record,
                {
                    "model": model.to_toml(),
                    "model_file": model.source,
                    "controller": model.controller.__dict__,
                    "feedforward": ff.describe(),
                    "trajectory": exp.trajectory.describe(),
                    "rate_hz": exp.rate,
                    "bus": cfg.as_dict(),
                    "clock": "realtime" if realtime else "lockstep",
                    "simulated": virtual,
                    # y[k] is the EncoderPosition answering the AmpCommand of tick k-1 (its
                    # SyncCounter): the synchronised exchange of dbc/README.md
                    "y_lag_samples": 1,
                    "exchange": "sync",
                    **exp.meta,
                },
            )
        if exp.publishes_status() and loopstatus.available(codec):
            recorder = loopstatus.LoopStatusPublisher(host_bus, codec, dt, recorder, canlog)
        loop = HilLoop(
            host_bus,
            clock,
            ref,
            ff,
            fb,
            v_min=model.amplifier.v_min,
            v_max=model.amplifier.v_max,
            resolution=model.encoder.resolution,
            codec=codec,
            recorder=recorder,
            canlog=canlog,
            stale_ticks=exp.stale_ticks,
            bitrate=cfg.nominal_bitrate or 1e6,
            bus_name=cfg.describe(),
            watchdog=Watchdog(
                dt, error_bound(model, ref), rail_share=rail_share(model, ref, dt, exp.rail_share)
            ),
            scale_check=ScaleCheck.for_model(model, dt) if exp.check_scale and exp.use_feedforward else None,
            preview=1 + int(getattr(ff, "preview", 0)),  # a non-causal feedforward reads further ahead
            scored_from=int(round(exp.score_from / dt)),
        )
        error = None
        LOG.info(
            "%s on %s: %d ticks at %g Hz, %s clock, record %s",
            exp.trajectory.name,
            cfg.describe(),
            ref.size,
            exp.rate,
            "real-time" if realtime else "lock-step",
            exp.record,
        )
        try:
            loop.run()
        except Exception as exc:  # noqa: BLE001 - reported to the caller with the stats
            error = exc
            if raise_errors:
                raise
        finally:
            LOG.info("stopped: %s after %d ticks", loop.stats.stop_reason, loop.stats.ticks)
        return Result(
            loop.stats,
            Path(exp.record) if exp.record else None,
            error,
            np.arange(ref.size) * dt,
            ref,
            node,
            loop.errors,
        )
    finally:
        if canlog is not None:
            canlog.close()  # closed by the loop's stop already, unless the set-up failed before it
        if node is not None:
            node.stop()
        host_bus.shutdown()
        if node_bus is not None:
            node_bus.shutdown()

"""The fixed-rate HIL loop: one exchange per tick over CAN, the same code on the simulator and a rig.

The exchange is synchronised (dbc/README.md): each ``AmpCommand`` is a SYNC that the node answers
with one ``EncoderPosition`` carrying the command's counter in ``SyncCounter``. Each tick: take the
answer to the previous tick's command (waiting up to the clock's ``answer_wait`` for it), compute
``u = u_ff + u_fb`` (clipped to the amplifier range), send the command. So y[k] answers u[k-1]
(a recording's ``y_lag_samples`` is 1) whatever the host's and the node's clocks do. The clock is
a seam: ``RealTimeClock`` (absolute deadlines, precise sleep then a short spin, missed ticks
skipped and counted, never sent in a burst) or ``LockStepClock`` (steps a simulated node
synchronously: deterministic, as fast as the CPU allows).

A tick without its answer (lost, late, stale, duplicated or rejected) holds the feedback output
and goes on with the feedforward; more than ``stale_ticks`` in a row is a stale encoder. Only the
node's frames are taken (receive filters where the bus has them; the host's own echo is never
counted or used). At start-up the node's heartbeat must show this DBC's protocol version and
``LayoutId`` and a ``MinCyclePeriod`` no longer than the loop's period.

Safety: a stale encoder, an amplifier fault, a non-finite value, a bus error, a protocol mismatch,
an unstable loop or an error beyond the stroke (``hil.safety``), SIGINT, SIGTERM or SIGHUP
(``hil.signals``) and any unexpected error stop the loop with a typed ``LoopError`` (or
``BusError``) and its name in ``stats.stop_reason``; on every exit path the output is commanded to
0 V and disabled first, then the recording is closed.
"""

from __future__ import annotations

import gc
import math
import time

import can
import numpy as np

from hil import protocol as P
from hil import seams
from hil.clocks import Clock, LockStepClock, RealTimeClock
from hil.errors import (
    AmplifierFault,
    BadInput,
    BusError,
    EncoderScale,
    ErrorBound,
    Interrupted,
    LoopError,
    LoopStalled,
    NodeDisabled,
    NodeNotFound,
    NodeTooSlow,
    NonFiniteValue,
    ProtocolMismatch,
    RecordingFailed,
    Saturated,
    SecondHost,
    SecondNode,
    StaleEncoder,
    StatusLost,
    UnexpectedStop,
    Unstable,
)
from hil.hysteresis import warm_up
from hil.node_link import NodeLink
from hil.safety import ScaleCheck, Watchdog, asked_limits
from hil.signals import STOP, signal_name
from hil.stats import FRAME_BITS, FRAME_BITS_WORST, LoopStats, _pct

__all__ = [
    "HilLoop",
    "Clock",
    "LockStepClock",
    "RealTimeClock",
    "LoopStats",
    "FRAME_BITS",
    "FRAME_BITS_WORST",
    "LoopError",
    "StaleEncoder",
    "LoopStalled",
    "AmplifierFault",
    "NonFiniteValue",
    "ProtocolMismatch",
    "NodeNotFound",
    "NodeTooSlow",
    "SecondNode",
    "SecondHost",
    "NodeDisabled",
    "StatusLost",
    "Interrupted",
    "Unstable",
    "Saturated",
    "ErrorBound",
    "EncoderScale",
    "RecordingFailed",
    "UnexpectedStop",
    "node_filters",
]


STALE_MAX_S = 1.0  # s: the longest stale limit accepted (beyond it the loop would run open)
STALL_S = 0.05  # s: a stall of the loop itself longer than this (or the stale limit) stops it
STALE_TIME_S = 0.010  # the default stale limit: 10 ms without a valid answer, at least 5 ticks


def default_stale_ticks(dt: float) -> int:
    """The default stale limit at period ``dt`` [s]: the ticks in ``STALE_TIME_S`` (at least 5).
    A time, not a tick count: an operating system (or a virtual machine's host) can stall a
    process for several milliseconds, whatever the loop rate, and a piezo on its feedforward
    with the feedback held is safe for that long; 5 ticks at 2 kHz (2.5 ms) was not."""
    return _ticks_in(STALE_TIME_S, dt)


def _ticks_in(seconds: float, dt: float) -> int:
    """The ticks of period ``dt`` in ``seconds`` (rounded up), at least 5."""
    return max(5, math.ceil(seconds / dt - 1e-9))


def max_stale_ticks(dt: float) -> int:
    """The most ticks without a fresh measurement a run may be allowed: those in ``STALE_MAX_S``."""
    return _ticks_in(STALE_MAX_S, dt)


def check_stale_ticks(stale_ticks: int | None, dt: float) -> None:
    """Refuse a stale limit below 0 or beyond ``max_stale_ticks`` (``None``: the default)."""
    most = max_stale_ticks(dt)
    if stale_ticks is not None and not 0 <= stale_ticks <= most:
        raise BadInput(
            f"--stale-ticks must be 0 to {most} (the ticks in {STALE_MAX_S:g} s at {1 / dt:g} Hz), "
            f"got {stale_ticks}: longer without a measurement is an open loop"
        )


def start_ticks(clock: Clock) -> tuple[float, float, float]:
    """Before a loop's first tick: the collector out of the way (collected first where ticks have
    deadlines, the start-up's objects frozen, collection off) and the clock started; the process
    CPU, the wall clock and the clock's spin at that moment [s] (``end_ticks``'s marks)."""
    if clock.deadlines:
        gc.collect()
    gc.freeze()
    gc.disable()
    clock.start()
    return time.process_time(), time.perf_counter(), clock.spun


def end_ticks(stats: LoopStats, clock: Clock, marks: tuple[float, float, float] | None, gc_was: bool) -> None:
    """After a loop's ticks, however they ended: its CPU and spin over their wall time into
    ``stats`` (``cpu_pct``, ``spin_pct``; nothing when it never started) and the collector as it
    was before ``start_ticks``."""
    if marks is not None:
        cpu0, wall0, spun0 = marks
        wall = time.perf_counter() - wall0
        if wall > 0:
            stats.cpu_pct = 100.0 * (time.process_time() - cpu0) / wall
            stats.spin_pct = 100.0 * (clock.spun - spun0) / wall
    if gc_was:
        gc.enable()
    gc.unfreeze()


def stalled(ticks: int, limit: int, dt: float) -> LoopStalled:
    """The stop of a loop whose process did not run for ``ticks`` ticks of ``dt`` [s], more than
    ``limit``: nothing was commanded meanwhile."""
    return LoopStalled(
        f"the loop did not run for {ticks} ticks ({ticks * dt * 1e3:.1f} ms; its process stalled), "
        f"more than the limit of {limit} ({limit * dt * 1e3:g} ms): the actuator was not commanded "
        "meanwhile (a node keeping the contract's 50 ms watchdog has disabled it)"
    )


def node_filters(codec: P.Codec | None = None) -> list[dict[str, int | bool]]:
    """python-can ``can_filters`` for the host: the node's frames, and commands (another host's
    are noticed; the host's own echo, on a bus that returns it, is told apart and dropped)."""
    c = codec or P.Codec()
    names = [
        n for n in ("AmpStatus", "EncoderPosition", "Heartbeat", "NodeInfo", "AmpCommand") if n in c.messages
    ]
    return [{"can_id": c.message(n).frame_id, "can_mask": 0x7FF, "extended": False} for n in names]


class HilLoop:
    """Feedforward plus feedback over CAN at a fixed rate.

    ``reference`` holds ``y_ref`` [m] per tick; ``feedforward.step(y_ref) -> u_ff`` [V];
    ``feedback.step(e) -> u_fb`` [V] with ``feedback.limit`` for anti-windup.
    ``resolution`` is the encoder's metres per count (from the host's model file).
    ``preview``: the feedforward sees the reference ``preview`` ticks ahead, compensating the
    loop's own delay (the command of tick k is measured at tick k+1).
    """

    def __init__(
        self,
        bus: can.BusABC,
        clock: Clock,
        reference: np.ndarray,
        feedforward: seams.Feedforward,
        feedback: seams.Feedback,
        *,
        v_min: float,
        v_max: float,
        resolution: float,
        codec: P.Codec | None = None,
        recorder: seams.Recorder | None = None,
        canlog: seams.CanLogger | None = None,
        stale_ticks: int | None = None,
        bitrate: float = 1e6,
        require_heartbeat: bool = True,
        preview: int = 1,
        watchdog: Watchdog | None = None,
        bus_name: str | None = None,
        scale_check: ScaleCheck | None = None,
        scored_from: int = 0,
    ) -> None:
        self.bus = bus
        self.clock = clock
        self.reference = np.asarray(reference, float)
        self.ff = feedforward
        self.fb = feedback
        self.v_min, self.v_max = float(v_min), float(v_max)
        self.res = float(resolution)
        self.codec = codec or P.Codec()
        self.recorder = recorder
        self.canlog = canlog
        check_stale_ticks(stale_ticks, clock.dt)
        self.stale_ticks = default_stale_ticks(clock.dt) if stale_ticks is None else int(stale_ticks)
        self.bitrate = bitrate
        self.require_heartbeat = require_heartbeat
        self.preview = int(preview)
        self.watchdog = watchdog or Watchdog(clock.dt)
        self.scale_check = scale_check  # None: the encoder scale is not checked
        if scored_from < 0:
            raise BadInput(f"scored_from must be a tick >= 0, got {scored_from}")
        self.scored_from = int(scored_from)  # the tracking-error figures start at this tick
        self.bus_name = bus_name or str(getattr(bus, "channel_info", "the bus"))
        self.node = NodeLink(
            bus, clock, self.codec, canlog=canlog, bus_name=self.bus_name, resolution=self.res
        )
        self.stats = LoopStats()
        self.errors = np.empty(0)  # tracking error [m] per tick, after a run
        self.stopped_safely = False

    # ------------------------------------------------------------------ run

    def connect(self) -> None:
        """Wait (output disabled) for the node's heartbeat and a first encoder frame."""
        warm_up()
        # the long first collection now, not between the handshake and tick 0 (``_run`` then
        # only looks at what is newer); the exchange keeps going until the loop starts
        if self.clock.deadlines:
            gc.collect()
        gc.freeze()
        try:
            self.node.handshake()
        except BaseException:
            gc.unfreeze()
            raise

    def run(self) -> LoopStats:
        """Run the whole reference; always ends with 0 V and the output disabled, and the
        recording closed with the true ``stop_reason``."""
        stop = self._stop = STOP
        with stop.installed():
            try:
                if self.require_heartbeat:
                    self.connect()  # output disabled: a signal here raises at once
                with stop.deferred():  # output driven: a signal stops at the next tick boundary
                    self._run()
            except KeyboardInterrupt:
                self.stats.stop_reason = "interrupted: SIGINT"
                raise Interrupted("stopped by Ctrl-C; output at 0 V and disabled") from None
            except Interrupted as exc:
                self.stats.stop_reason = f"interrupted: {signal_name(stop.signum)}"
                raise exc from None
            except (LoopError, BusError) as exc:
                self.stats.stop_reason = f"{type(exc).__name__}: {exc}"
                raise
            except Exception as exc:  # noqa: BLE001 - whatever it is, the output goes to 0 V first
                failed = [getattr(out, "failed", None) for out in self._outputs()]
                if any(exc is f for f in failed if f is not None):  # a row or frame not written: a full disk
                    self.stats.stop_reason = f"RecordingFailed: {exc}"
                    raise RecordingFailed(
                        f"{exc}; what was written before it is kept; output at 0 V and disabled"
                    ) from None
                self.stats.stop_reason = f"UnexpectedStop: {type(exc).__name__}: {exc}"
                raise UnexpectedStop(f"{type(exc).__name__}: {exc}; output at 0 V and disabled") from exc
            finally:
                s = self.stats
                s.rt_priority = getattr(self.clock, "priority", None)
                s.node_min_period_s = self.node.node_min_period
                if not s.ticks:  # stopped before tick 0: what the start-up rejected still counts
                    s.rejected = dict(self.node.e2e.rejected)
                    s.rejected_total = self.node.e2e.total_rejected
                with stop.deferred():
                    try:
                        self.safe_stop()
                    finally:
                        self.clock.stop()  # e.g. the thread's real-time priority undone
        return self.stats

    def _outputs(self) -> list[object]:
        """What the run writes (a row or frame that failed there is a full disk, not a bug)."""
        return [self.recorder, self.canlog]

    def safe_stop(self) -> None:
        """Command 0 V, disabled, and let it reach the node; never raises."""
        try:
            node = self.node
            if not node.sent:  # it never commanded the node (e.g. another host found first):
                self.stopped_safely = True  # nothing of this loop to undo, and no one to disturb
                return
            for _ in range(3):
                node.send(0.0, 0)
                self.clock.settle()
            self.stopped_safely = True
            node.log_answers()  # the node's answers to them, and its last status
        except Exception as exc:  # the bus may be the thing that failed
            if self.stats.stop_reason == "completed":
                self.stats.stop_reason = f"could not command 0 V: {exc}"
        finally:
            # the feedforward's saturated ticks (the PI inverse's, or the augmented feedforward's
            # own), counted before the statistics go to the sidecar
            inv = getattr(self.ff, "inverse", self.ff)
            saturated = getattr(inv, "saturated", None)
            if saturated is not None:
                self.stats.ff_saturated = int(saturated)
            try:
                if self.recorder is not None:
                    self.recorder.close(statistics=self.stats.as_dict())
            finally:  # the CAN log is closed (its last frames written) even if the recording failed
                if self.canlog is not None:
                    try:
                        self.canlog.close()
                    except OSError as exc:  # a full disk: the stop's own error, if any, stands
                        if self.stats.stop_reason == "completed":
                            self.stats.stop_reason = f"RecordingFailed: {exc}"
                            raise RecordingFailed(f"{exc}; the frames before it are kept") from None

    def _run(self) -> None:
        ref = self.reference
        n = ref.size
        ahead = np.concatenate([ref[self.preview :], np.full(min(self.preview, n), ref[-1])])
        prime = getattr(self.ff, "prime", None)  # a feedforward with a preview: the reference's start
        if prime is not None and n:
            prime(np.concatenate([ref[: self.preview], np.full(max(0, self.preview - n), ref[-1])]))
        # a feedforward that knows the sensor's error corrects the measurement before the feedback
        correct = getattr(self.ff, "correct_measurement", None)
        dt = self.clock.dt
        ff_step, fb = self.ff.step, self.fb
        fb_step = fb.step
        v_min, v_max, res = self.v_min, self.v_max, self.res
        q = self.codec.message("AmpCommand").get_signal_by_name("VoltageSetpoint").scale
        rec = self.recorder.write if self.recorder is not None else None
        stale_limit = self.stale_ticks
        # the loop's own stall: the stale limit, but never below the contract's 50 ms watchdog (a
        # shorter one the node rides through holding its output, as it does a lost frame)
        stall_limit = max(stale_limit, math.ceil(STALL_S / dt))
        # a node stepped in this thread (the in-process simulator) stalls with it and steps the
        # ticks it missed: nothing ran unwatched
        watch_stall = getattr(self.clock, "on_tick", None) is None
        node = self.node
        receive, supervise, drive = node.receive, node.supervise, node.drive
        t_start = np.zeros(n)
        t_done = np.zeros(n)
        t_begin = np.zeros(n)
        latency = np.zeros(n)
        answer = np.full(n, np.nan)  # command sent to its answer's arrival [s] (frame stamps)
        executed = np.zeros(n, dtype=bool)
        fresh = np.zeros(n, dtype=bool)
        err = np.zeros(n)
        cmd = np.zeros(n)  # the commands, for the scale check
        scale = self.scale_check
        check_at = scale.first if scale is not None else n  # the next tick the scale check runs at
        perf = time.perf_counter
        clock = self.clock
        stop = self._stop
        wd = self.watchdog
        wd_clipped = wd.clipped
        # a feedforward this near a limit asks for it (``safety.asked_limits``): no loss of control
        ff_lo, ff_hi = asked_limits(v_min, v_max)
        e_max = wd.error_bound
        # no garbage-collector pauses inside the loop: the tick allocates no reference cycles
        gc_was_enabled = gc.isenabled()
        age = 0
        clipped = 0
        frames0 = node.frames
        marks = None  # process CPU, wall clock and spin at the first tick [s]
        try:
            marks = start_ticks(clock)
            k_prev = -1
            while True:
                k = clock.wait()
                # a signal during the last wait stops the run too: never reported as completed
                if stop.signum is not None:
                    raise Interrupted(f"stopped by {signal_name(stop.signum)}; output at 0 V and disabled")
                if k >= n:
                    break
                if k - k_prev > stall_limit + 1 and watch_stall:  # skipped: this process did not run
                    raise stalled(k - k_prev - 1, stall_limit, dt)
                k_prev = k
                t0 = perf()
                got = receive()
                supervise()
                age = 0 if got else age + 1
                if age > stale_limit:
                    raise StaleEncoder(node.stale(age, stale_limit))
                y = node.counts * res  # type: ignore[operator]  # set by connect()
                if correct is not None:
                    y = correct(y)
                y_ref = ref[k]
                e = y_ref - y
                if e > e_max or e < -e_max:
                    try:
                        wd.error(k, e)
                    except LoopError:  # the sample that stops the run is recorded (its tick
                        # counted, its error in the figures), then 0 V follows
                        executed[k], fresh[k], err[k] = True, got, e
                        t_start[k], t_begin[k], t_done[k] = clock.t_tick, t0, perf()
                        if rec is not None:
                            rec(k * dt, 0.0, y, y_ref, e, 0.0, 0.0, 1.0 if got else 0.0)
                        raise
                # without a fresh measurement the feedback holds its output; feedforward goes on
                u_fb = fb_step(e) if got else fb.u_prev
                fresh[k] = got
                if got:
                    answer[k] = node.enc_time - node.sent_stamp
                u_ff = ff_step(ahead[k])
                u = u_ff + u_fb
                if not (u == u and abs(u) < math.inf):
                    raise NonFiniteValue(f"non-finite command at t={k * dt:.4f} s: u_ff={u_ff}, u_fb={u_fb}")
                if u > v_max:
                    u = v_max
                    fb.limit(u - u_ff)
                    clipped += 1
                    wd_clipped(k, 1, u_ff >= ff_hi)
                elif u < v_min:
                    u = v_min
                    fb.limit(u - u_ff)
                    clipped += 1
                    wd_clipped(k, -1, u_ff <= ff_lo)
                drive(u)
                u = round(u / q) * q  # the voltage as the frame carries it: what is recorded
                t1 = perf()
                t_start[k] = clock.t_tick
                t_done[k] = t1
                t_begin[k] = t0
                latency[k] = t1 - node.enc_arrival
                executed[k] = True
                err[k] = e
                if rec is not None:
                    rec(k * dt, u, y, y_ref, e, u_ff, u_fb, 1.0 if got else 0.0)
                cmd[k] = u
                if k >= check_at:  # a few ticks of the first second only
                    y_k = ref[: k + 1] - err[: k + 1]
                    check_at = scale.at(k, cmd, y_k, fresh, executed)  # type: ignore[union-attr]
        finally:
            end_ticks(self.stats, clock, marks, gc_was_enabled)
            self.errors = np.where(executed, err, np.nan)  # per tick; NaN where a tick was missed
            self._finish_stats(t_start, t_begin, t_done, latency, executed, fresh, err, clipped, frames0)
            ans = answer[executed & fresh & ~np.isnan(answer)] * 1e6
            self.stats.answer_p50_us, self.stats.answer_p99_us = _pct(ans, 50), _pct(ans, 99)

    def _finish_stats(
        self,
        t_start: np.ndarray,
        t_begin: np.ndarray,
        t_done: np.ndarray,
        latency: np.ndarray,
        executed: np.ndarray,
        fresh: np.ndarray,
        err: np.ndarray,
        clipped: int,
        frames0: int,
    ) -> None:
        s = self.stats
        dt = self.clock.dt
        idx = np.flatnonzero(executed)
        s.ticks = int(idx.size)
        s.stale_ticks = int(np.count_nonzero(executed & ~fresh))
        s.missed = min(int(self.clock.missed), executed.size - s.ticks)  # none past the end
        s.clipped = clipped
        s.rejected = dict(self.node.e2e.rejected)
        s.rejected_total = self.node.e2e.total_rejected
        if s.ticks + s.missed:
            s.missed_pct = 100.0 * s.missed / (s.ticks + s.missed)
        if idx.size < 2:
            return
        ts = t_start[idx]
        span = ts[-1] - ts[0]
        s.duration_s = float(span)
        s.rate_hz = float((idx.size - 1) / span) if span > 0 else 0.0
        # period jitter: deviation of consecutive executed ticks from their nominal spacing
        nominal = np.diff(idx) * dt
        jit = np.abs(np.diff(ts) - nominal) * 1e6
        s.jitter_p50_us, s.jitter_p99_us = _pct(jit, 50), _pct(jit, 99)
        s.jitter_max_us = float(jit.max())
        comp = (t_done[idx] - t_begin[idx]) * 1e6
        s.compute_p50_us, s.compute_p99_us = _pct(comp, 50), _pct(comp, 99)
        lat = latency[executed & fresh] * 1e6  # a tick without a fresh answer measures an old frame
        s.latency_p50_us, s.latency_p99_us = _pct(lat, 50), _pct(lat, 99)
        sim_time = (idx[-1] - idx[0] + 1) * dt
        # the frames of the run both ways, the recorder's own (LoopStatus) included: what the bus carried
        sent_by_recorder = int(getattr(self.recorder, "sent", 0))
        s.frames_per_s = float((self.node.frames - frames0 + sent_by_recorder) / sim_time)
        s.bus_load_base_bps = float(self.bitrate)
        s.bus_load_pct = 100.0 * s.frames_per_s * FRAME_BITS / self.bitrate
        s.bus_load_worst_pct = 100.0 * s.frames_per_s * FRAME_BITS_WORST / self.bitrate
        # tracking error over the ticks with a fresh measurement (a held one is not a measurement),
        # from ``scored_from`` on (a prefix such as ``--demag``'s sine is not the trajectory judged)
        s.scored_from_tick = self.scored_from
        scored = executed & fresh
        scored[: self.scored_from] = False
        e = err[scored]
        if e.size == 0:
            return
        s.max_abs_error_m = float(np.max(np.abs(e)))
        s.rms_error_m = float(np.sqrt(np.mean(e * e)))

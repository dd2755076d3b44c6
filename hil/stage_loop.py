"""The loop of a stage of several axes: every axis in the same tick, one node per axis.

``StageLoop`` is ``HilLoop`` (``hil.loop``: its stop handling, timing and statistics) with one
``NodeLink`` per axis (each on its own bus object, filtered to its node's identifiers, so no link
takes another's frames): each tick takes every node's answer (one deadline for all), computes
each axis's feedforward and feedback, decouples the feedforward (``(I + C)^-1``, the stage's
coupling inverted) and sends every command back to back (dbc/README.md, *Node ids*). Any axis's
stop stops all: every node is commanded 0 V and disabled, and the stop's message names the axis.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable, Sequence

import can
import numpy as np

from hil import protocol as P
from hil import seams
from hil.clocks import Clock
from hil.errors import (
    BadInput,
    Interrupted,
    NonFiniteValue,
    RecordingFailed,
    StaleEncoder,
)
from hil.hysteresis import warm_up
from hil.loop import HilLoop, end_ticks, stalled, start_ticks
from hil.node_link import NodeLink, handshake
from hil.safety import Watchdog, asked_limits
from hil.signals import signal_name
from hil.stats import FRAME_BITS, FRAME_BITS_WORST, _pct

# the figures of one axis that its own recording's sidecar gives where a one-axis reader looks
AXIS_FIGURES = ("rms_error_m", "max_abs_error_m", "stale_ticks", "clipped", "rejected", "rejected_total")
BUS_LOAD_REFUSE_PCT = 80.0  # a stage whose load is above this share of the bit rate is refused


def stage_frames_per_s(n_axes: int, rate: float, realtime: bool = True) -> float:
    """The frames per second [1/s] a stage of ``n_axes`` takes at loop ``rate`` [Hz]: a command and
    an answer per axis and tick, each node's AmpStatus (100/s), Heartbeat and NodeInfo (10/s each),
    and the host's LoopStatus per axis (100/s, in real time)."""
    per_axis = 2.0 * rate + 100.0 + 20.0 + (100.0 if realtime else 0.0)
    return n_axes * per_axis


CLASSIC_MAX_BITRATE = 1e6  # [bit/s] classic CAN's highest bit rate (ISO 11898)


def check_bus_load(n_axes: int, rate: float, bitrate: float, realtime: bool = True) -> None:
    """Refuse (``BadInput``) a stage whose load (8-byte frames with typical stuffing) is above
    ``BUS_LOAD_REFUSE_PCT`` of ``bitrate`` [bit/s]: answers would queue and arrive late."""
    fps = stage_frames_per_s(n_axes, rate, realtime)
    load = 100.0 * fps * FRAME_BITS / bitrate
    if load > BUS_LOAD_REFUSE_PCT:
        most = max(0, math.floor(BUS_LOAD_REFUSE_PCT / 100.0 * bitrate / FRAME_BITS / (fps / n_axes)))
        worst = 100.0 * fps * FRAME_BITS_WORST / bitrate
        raise BadInput(
            f"{n_axes} axes at {rate:g} Hz take {fps:,.0f} frames/s, {load:.0f} % of a "
            f"{bitrate / 1e3:g} kbit/s bus ({worst:.0f} % at worst-case stuffing; more than "
            f"{BUS_LOAD_REFUSE_PCT:g} %): at most {most} {'axis fits' if most == 1 else 'axes fit'}; "
            "lower the rate"
            + (
                " or raise --bitrate"
                if bitrate < CLASSIC_MAX_BITRATE
                else f" (classic CAN's {CLASSIC_MAX_BITRATE / 1e6:g} Mbit/s is the most there is)"
            )
        )


class StageLoop(HilLoop):
    """Feedforward plus feedback for every axis of a stage, over CAN, in one fixed-rate loop.

    ``buses``, ``codecs``, ``references`` [m per tick], ``feedforwards``, ``feedbacks``,
    ``ranges`` ([V] pairs), ``resolutions`` [m/count], ``names`` and ``recorders`` per axis, in one
    order; ``decoupling``: the matrix the feedforward voltages are multiplied by (None: none)."""

    def __init__(
        self,
        buses: Sequence[can.BusABC],
        clock: Clock,
        references: Sequence[np.ndarray],
        feedforwards: Sequence[seams.Feedforward],
        feedbacks: Sequence[seams.Feedback],
        *,
        names: Sequence[str],
        codecs: Sequence[P.Codec],
        ranges: Sequence[tuple[float, float]],
        resolutions: Sequence[float],
        recorders: Sequence[seams.Recorder | None] | None = None,
        canlog: seams.CanLogger | None = None,
        stale_ticks: int | None = None,
        bitrate: float = 1e6,
        preview: int = 1,
        watchdogs: Sequence[Watchdog] | None = None,
        bus_name: str | None = None,
        decoupling: np.ndarray | None = None,
        scored_from: int = 0,
        pump: Callable[[], None] | None = None,
    ) -> None:
        n = len(names)
        for what, seq in (
            ("buses", buses),
            ("references", references),
            ("feedforwards", feedforwards),
            ("feedbacks", feedbacks),
            ("codecs", codecs),
            ("ranges", ranges),
            ("resolutions", resolutions),
        ):
            if len(seq) != n:
                raise BadInput(f"a stage of {n} axes needs {n} {what}, got {len(seq)}")
        lengths = {len(r) for r in references}
        if len(lengths) != 1:
            raise BadInput(f"the axes' references differ in length: {sorted(lengths)} ticks")
        super().__init__(
            buses[0],
            clock,
            references[0],
            feedforwards[0],
            feedbacks[0],
            v_min=ranges[0][0],
            v_max=ranges[0][1],
            resolution=resolutions[0],
            codec=codecs[0],
            canlog=canlog,
            stale_ticks=stale_ticks,
            bitrate=bitrate,
            preview=preview,
            watchdog=watchdogs[0] if watchdogs else None,
            bus_name=bus_name,
            scored_from=scored_from,
        )
        self.names = list(names)
        self.references = [np.asarray(r, float) for r in references]
        self.ffs, self.fbs = list(feedforwards), list(feedbacks)
        self.ranges = [(float(a), float(b)) for a, b in ranges]
        self.resolutions = [float(r) for r in resolutions]
        self.recorders = list(recorders) if recorders is not None else [None] * n
        self.watchdogs = list(watchdogs) if watchdogs else [Watchdog(clock.dt) for _ in range(n)]
        self.decoupling = None if decoupling is None else np.asarray(decoupling, float)
        if self.decoupling is not None and self.decoupling.shape != (n, n):
            raise BadInput(f"a decoupling matrix of {n} x {n} for {n} axes, got {self.decoupling.shape}")
        base = self.bus_name
        self.links = [
            NodeLink(
                bus,
                clock,
                codec,
                canlog=canlog,
                bus_name=f"{base}, axis {name} (node {codec.node_id})",
                resolution=res,
                axis=name,
            )
            for bus, codec, name, res in zip(buses, codecs, names, resolutions, strict=True)
        ]
        self.node = self.links[0]
        self.pump = pump  # reads the shared bus into every link's queue once a tick (``hil.bus.Demux``)
        self.recorder = None  # the axes' recorders are closed by ``safe_stop``
        self.axis_errors: dict[str, np.ndarray] = {}

    # ------------------------------------------------------------------ start and stop

    def connect(self) -> None:
        """Wait (outputs disabled) for every node's heartbeat, NodeInfo and answers."""
        warm_up()
        if self.clock.deadlines:
            gc.collect()
        gc.freeze()
        try:
            handshake(self.links, self.clock, need_info=True)
        except BaseException:
            gc.unfreeze()
            raise

    def run(self):
        try:
            return super().run()
        finally:
            s = self.stats
            if not s.ticks:  # stopped before tick 0: what the start-up rejected, every node's
                self._sum_rejected()

    def _outputs(self) -> list[object]:
        return [*self.recorders, self.canlog]

    def _sum_rejected(self) -> None:
        """The run's rejected frames: every node's, by reason."""
        s = self.stats
        s.rejected = {}
        for link in self.links:
            for k, v in link.e2e.rejected.items():
                s.rejected[k] = s.rejected.get(k, 0) + v
        s.rejected_total = sum(link.e2e.total_rejected for link in self.links)

    def safe_stop(self) -> None:
        """Command every node 0 V, disabled, and let it reach them; then close every recording."""
        try:
            sent = [link for link in self.links if link.sent]
            if not sent:
                self.stopped_safely = True
            else:
                for _ in range(3):
                    for link in sent:
                        link.send(0.0, 0)
                    self.clock.settle()
                self.stopped_safely = True
                for link in sent:
                    link.log_answers()
        except Exception as exc:  # the bus may be the thing that failed
            if self.stats.stop_reason == "completed":
                self.stats.stop_reason = f"could not command 0 V: {exc}"
        finally:
            saturated = 0
            for ff in self.ffs:
                inv = getattr(ff, "inverse", ff)
                saturated += int(getattr(inv, "saturated", 0) or 0)
            self.stats.ff_saturated = saturated
            failure: OSError | None = None
            stats = self.stats.as_dict()
            for name, rec in zip(self.names, self.recorders, strict=True):
                if rec is None:
                    continue
                # each axis's recording: its own figures where a one-axis reader looks for them,
                # the whole run's beside them (``axes``, ``stage``)
                own = stats.get("axes", {}).get(name, {})
                mine = {
                    **stats,
                    "axis": name,
                    "stage": {k: stats[k] for k in AXIS_FIGURES if k in stats},
                    **{k: own[k] for k in AXIS_FIGURES if k in own},
                }
                try:
                    rec.close(statistics=mine)
                except OSError as exc:  # every recording closed; the first failure reported
                    failure = failure or exc
            if self.canlog is not None:
                try:
                    self.canlog.close()
                except OSError as exc:
                    failure = failure or exc
            if failure is not None and self.stats.stop_reason == "completed":
                self.stats.stop_reason = f"RecordingFailed: {failure}"
                raise RecordingFailed(f"{failure}; what was written before it is kept") from None

    # ------------------------------------------------------------------ the ticks

    def _run(self) -> None:
        names, links = self.names, self.links
        na = len(names)
        n = self.references[0].size
        p = self.preview
        refs = self.references
        aheads = [np.concatenate([r[p:], np.full(min(p, n), r[-1])]) if n else r for r in refs]
        for ff, r in zip(self.ffs, refs, strict=True):
            prime = getattr(ff, "prime", None)
            if prime is not None and n:
                prime(np.concatenate([r[:p], np.full(max(0, p - n), r[-1])]))
        corrects = [getattr(ff, "correct_measurement", None) for ff in self.ffs]
        dt = self.clock.dt
        clock = self.clock
        stale_limit = self.stale_ticks
        stall_limit = max(stale_limit, math.ceil(0.05 / dt))
        watch_stall = getattr(clock, "on_tick", None) is None
        D = self.decoupling
        pump = self.pump
        D_rows = None if D is None else [list(map(float, row)) for row in D]
        q = self.codec.message("AmpCommand").get_signal_by_name("VoltageSetpoint").scale
        recs = [r.write if r is not None else None for r in self.recorders]
        ff_steps = [ff.step for ff in self.ffs]
        fbs = self.fbs
        ranges, res = self.ranges, self.resolutions
        asked = [asked_limits(lo, hi) for lo, hi in ranges]  # a clip the feedforward asks for
        wds = self.watchdogs
        executed = np.zeros(n, dtype=bool)
        fresh_all = np.zeros(n, dtype=bool)
        fresh = np.zeros((na, n), dtype=bool)
        err = np.zeros((na, n))
        t_start, t_begin, t_done, latency = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
        ages = [0] * na
        clipped = [0] * na  # per axis
        frames0 = sum(link.frames for link in links)
        perf = time.perf_counter
        stop = self._stop
        gc_was_enabled = gc.isenabled()
        marks = None
        u_ffraw = [0.0] * na
        got = [False] * na
        ys = [0.0] * na
        axis = 0
        try:
            marks = start_ticks(clock)
            k_prev = -1
            while True:
                k = clock.wait()
                if stop.signum is not None:
                    raise Interrupted(f"stopped by {signal_name(stop.signum)}; output at 0 V and disabled")
                if k >= n:
                    break
                if k - k_prev > stall_limit + 1 and watch_stall:
                    raise stalled(k - k_prev - 1, stall_limit, dt)
                k_prev = k
                t0 = perf()
                if pump is not None:
                    pump()
                wait = clock.answer_wait
                until = t0 + wait if wait > 0 else None
                for axis in range(na):
                    link = links[axis]
                    g = link.receive(until) if until is not None else link.receive()
                    link.supervise()
                    got[axis] = g
                    ages[axis] = 0 if g else ages[axis] + 1
                    if ages[axis] > stale_limit:
                        raise StaleEncoder(f"axis {names[axis]}: " + link.stale(ages[axis], stale_limit))
                    y = link.counts * res[axis]  # type: ignore[operator]
                    c = corrects[axis]
                    ys[axis] = c(y) if c is not None else y
                    u_ffraw[axis] = ff_steps[axis](aheads[axis][k])
                if D_rows is not None:
                    u_ff = [sum(d * v for d, v in zip(row, u_ffraw, strict=True)) for row in D_rows]
                else:
                    u_ff = u_ffraw
                for axis in range(na):
                    y = ys[axis]
                    y_ref = refs[axis][k]
                    e = y_ref - y
                    wd = wds[axis]
                    if e > wd.error_bound or e < -wd.error_bound:
                        wd.error(k, e)
                    fb = fbs[axis]
                    g = got[axis]
                    u_fb = fb.step(e) if g else fb.u_prev
                    uf = u_ff[axis]
                    u = uf + u_fb
                    if not (u == u and abs(u) < math.inf):
                        raise NonFiniteValue(
                            f"axis {names[axis]}: non-finite command at t={k * dt:.4f} s: "
                            f"u_ff={uf}, u_fb={u_fb}"
                        )
                    lo, hi = ranges[axis]
                    if u > hi:
                        u = hi
                        fb.limit(u - uf)
                        clipped[axis] += 1
                        wd.clipped(k, 1, uf >= asked[axis][1])
                    elif u < lo:
                        u = lo
                        fb.limit(u - uf)
                        clipped[axis] += 1
                        wd.clipped(k, -1, uf <= asked[axis][0])
                    links[axis].drive(u)
                    u = round(u / q) * q
                    fresh[axis, k] = g
                    err[axis, k] = e
                    rec = recs[axis]
                    if rec is not None:
                        rec(k * dt, u, y, y_ref, e, uf, u_fb, 1.0 if g else 0.0)
                t1 = perf()
                t_start[k] = clock.t_tick
                t_begin[k] = t0
                t_done[k] = t1
                latency[k] = t1 - links[0].enc_arrival
                executed[k] = True
                fresh_all[k] = all(got)
        finally:
            end_ticks(self.stats, clock, marks, gc_was_enabled)
            self._finish_axes(
                t_start, t_begin, t_done, latency, executed, fresh, fresh_all, err, clipped, frames0
            )

    def _finish_axes(
        self,
        t_start: np.ndarray,
        t_begin: np.ndarray,
        t_done: np.ndarray,
        latency: np.ndarray,
        executed: np.ndarray,
        fresh: np.ndarray,
        fresh_all: np.ndarray,
        err: np.ndarray,
        clipped: list[int],
        frames0: int,
    ) -> None:
        s = self.stats
        dt = self.clock.dt
        idx = np.flatnonzero(executed)
        s.ticks = int(idx.size)
        s.stale_ticks = int(np.count_nonzero(executed & ~fresh_all))  # ticks any axis was stale
        s.missed = min(int(self.clock.missed), executed.size - s.ticks)
        s.clipped = sum(clipped)
        self._sum_rejected()
        if s.ticks + s.missed:
            s.missed_pct = 100.0 * s.missed / (s.ticks + s.missed)
        s.scored_from_tick = self.scored_from
        axes: dict[str, dict] = {}
        for i, name in enumerate(self.names):
            scored = executed & fresh[i]
            scored[: self.scored_from] = False
            e = err[i][scored]
            self.axis_errors[name] = np.where(executed, err[i], np.nan)
            axes[name] = {
                "node_id": self.links[i].codec.node_id,
                "stale_ticks": int(np.count_nonzero(executed & ~fresh[i])),
                "rms_error_m": float(np.sqrt(np.mean(e * e))) if e.size else 0.0,
                "max_abs_error_m": float(np.max(np.abs(e))) if e.size else 0.0,
                "rejected_total": self.links[i].e2e.total_rejected,
                "rejected": dict(self.links[i].e2e.rejected),
                "clipped": clipped[i],
            }
        s.axes = axes  # type: ignore[attr-defined]  # a stage's: per axis, beside the whole's
        self.errors = self.axis_errors[self.names[0]] if self.names else np.empty(0)
        if axes:
            s.rms_error_m = max(a["rms_error_m"] for a in axes.values())
            s.max_abs_error_m = max(a["max_abs_error_m"] for a in axes.values())
        if idx.size < 2:
            return
        ts = t_start[idx]
        span = ts[-1] - ts[0]
        s.duration_s = float(span)
        s.rate_hz = float((idx.size - 1) / span) if span > 0 else 0.0
        jit = np.abs(np.diff(ts) - np.diff(idx) * dt) * 1e6
        s.jitter_p50_us, s.jitter_p99_us = _pct(jit, 50), _pct(jit, 99)
        s.jitter_max_us = float(jit.max())
        comp = (t_done[idx] - t_begin[idx]) * 1e6
        s.compute_p50_us, s.compute_p99_us = _pct(comp, 50), _pct(comp, 99)
        lat = latency[executed & fresh_all] * 1e6
        s.latency_p50_us, s.latency_p99_us = _pct(lat, 50), _pct(lat, 99)
        sim_time = (idx[-1] - idx[0] + 1) * dt
        sent_by_recorders = sum(int(getattr(r, "sent", 0)) for r in self.recorders if r is not None)
        frames = sum(link.frames for link in self.links) - frames0 + sent_by_recorders
        s.frames_per_s = float(frames / sim_time)
        s.bus_load_base_bps = float(self.bitrate)
        s.bus_load_pct = 100.0 * s.frames_per_s * FRAME_BITS / self.bitrate
        s.bus_load_worst_pct = 100.0 * s.frames_per_s * FRAME_BITS_WORST / self.bitrate

"""The fixed-rate HIL loop: one exchange per tick over CAN, the same code on the simulator and a rig.

Each tick: take the newest valid encoder frame, compute ``u = u_ff + u_fb`` (clipped to the
amplifier range), send the command. The clock is a seam: ``RealTimeClock`` (absolute deadlines,
sleep then a short spin, missed ticks skipped and counted, never sent in a burst) or
``LockStepClock`` (steps a simulated node synchronously: deterministic, as fast as the CPU allows).

A tick without a fresh valid encoder frame (lost, late or rejected) holds the feedback output
and goes on with the feedforward; more than ``stale_ticks`` in a row is a stale encoder.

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
from hil.bus import drain
from hil.clocks import Clock, LockStepClock, RealTimeClock
from hil.errors import (
    AmplifierFault,
    BusError,
    ErrorBound,
    Interrupted,
    LoopError,
    NodeNotFound,
    NonFiniteValue,
    ProtocolMismatch,
    StaleEncoder,
    UnexpectedStop,
    Unstable,
)
from hil.hysteresis import warm_up
from hil.safety import Watchdog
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
    "AmplifierFault",
    "NonFiniteValue",
    "ProtocolMismatch",
    "NodeNotFound",
    "Interrupted",
    "Unstable",
    "ErrorBound",
    "UnexpectedStop",
]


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
        bus,
        clock: Clock,
        reference: np.ndarray,
        feedforward,
        feedback,
        *,
        v_min: float,
        v_max: float,
        resolution: float,
        codec: P.Codec | None = None,
        recorder=None,
        canlog=None,
        stale_ticks: int = 5,
        bitrate: float = 1e6,
        require_heartbeat: bool = True,
        preview: int = 1,
        watchdog: Watchdog | None = None,
    ):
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
        self.stale_ticks = int(stale_ticks)
        self.bitrate = bitrate
        self.require_heartbeat = require_heartbeat
        self.preview = int(preview)
        self.watchdog = watchdog or Watchdog(clock.dt)
        c = self.codec
        self._id_cmd = c.message("AmpCommand").frame_id
        self._id_enc = c.message("EncoderPosition").frame_id
        self._id_status = c.message("AmpStatus").frame_id
        self._id_hb = c.message("Heartbeat").frame_id
        self._enc_cmd = c.fast_encoder("AmpCommand")
        self._dec_enc = c.fast_decoder("EncoderPosition")
        self._dec_status = c.fast_decoder("AmpStatus")
        self._dec_hb = c.fast_decoder("Heartbeat")
        self._i_counts = c.signal_names("EncoderPosition").index("PositionCounts")
        self._i_lost = c.signal_names("EncoderPosition").index("SignalLost")
        self._i_over = c.signal_names("EncoderPosition").index("Overspeed")
        self._i_enc_ctr = c.signal_names("EncoderPosition").index("Counter")
        names = c.signal_names("AmpStatus")
        self._i_state, self._i_fault = names.index("State"), names.index("FaultCode")
        self._i_st_ctr = names.index("Counter")
        names = c.signal_names("Heartbeat")
        self._i_ver, self._i_hash = names.index("ProtocolVersion"), names.index("LayoutHash")
        self.e2e = P.E2EReceiver()
        self._counter = 0
        self.heartbeat_seen = False
        self.counts: int | None = None
        self.enc_time = 0.0
        self.enc_arrival = 0.0
        self.frames = 0
        self.stats = LoopStats()
        self.errors = np.empty(0)  # tracking error [m] per tick, after a run
        self.stopped_safely = False

    # ------------------------------------------------------------------ frames

    def _send(self, volts: float, enable: int) -> None:
        data = self._enc_cmd(VoltageSetpoint=volts, OutputEnable=enable, Counter=self._counter)
        self._counter = (self._counter + 1) & 0xF
        msg = can.Message(
            arbitration_id=self._id_cmd,
            data=data,
            is_extended_id=False,
            timestamp=self.clock.stamp(self.enc_time),  # the encoder-to-command latency's end
        )
        try:
            self.bus.send(msg)
        except Exception as exc:
            raise BusError(f"CAN send on {self.bus.channel_info} failed: {exc}") from exc
        self.frames += 1
        if self.canlog is not None:
            self.canlog(msg)

    def _receive(self) -> bool:
        """Process waiting frames; True when a fresh valid encoder frame arrived."""
        fresh = False
        e2e = self.e2e
        for msg in drain(self.bus):
            self.frames += 1
            if self.canlog is not None:
                self.canlog(msg)
            fid = msg.arbitration_id
            if fid == self._id_enc:
                f = self._dec_enc(msg.data)
                if f is None:
                    e2e.reject("crc" if len(msg.data) == 8 else "dlc")
                elif not e2e.check_counter(fid, f[self._i_enc_ctr]):
                    pass
                elif f[self._i_lost] or f[self._i_over]:
                    e2e.reject("encoder_flag")
                else:
                    self.counts = f[self._i_counts]
                    self.enc_time = msg.timestamp  # the node's (or the interface's) stamp
                    self.enc_arrival = time.perf_counter()
                    fresh = True
            elif fid == self._id_status:
                f = self._dec_status(msg.data)
                if f is None:
                    e2e.reject("crc" if len(msg.data) == 8 else "dlc")
                elif e2e.check_counter(fid, f[self._i_st_ctr]) and f[self._i_state] == P.STATE_FAULT:
                    code = int(f[self._i_fault])
                    name = _fault_name(self.codec, code)
                    raise AmplifierFault(f"amplifier reports a fault: {name} (code {code})")
            elif fid == self._id_hb:
                f = self._dec_hb(msg.data)
                if f is None:
                    e2e.reject("crc" if len(msg.data) == 8 else "dlc")
                    continue
                ver, h = int(f[self._i_ver]), int(f[self._i_hash])
                if ver != self.codec.version or h != self.codec.layout_hash:
                    raise ProtocolMismatch(
                        f"node speaks protocol version {ver} (layout hash {h:#010x}), this host "
                        f"{self.codec.version} ({self.codec.layout_hash:#010x}): refusing to drive it"
                    )
                self.heartbeat_seen = True
        return fresh

    # ------------------------------------------------------------------ run

    def connect(self) -> None:
        """Wait (output disabled) for the node's heartbeat and a first encoder frame."""
        warm_up()
        clock = self.clock
        clock.start()
        for _ in range(clock.handshake_budget()):
            self._send(0.0, 0)
            self._receive()
            if self.heartbeat_seen and self.counts is not None:
                return
            clock.wait()
        what = "heartbeat" if not self.heartbeat_seen else "encoder frame"
        raise NodeNotFound(f"no {what} from the piezo node on {self.bus.channel_info}")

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
                self.stats.stop_reason = f"UnexpectedStop: {type(exc).__name__}: {exc}"
                raise UnexpectedStop(f"{type(exc).__name__}: {exc}; output at 0 V and disabled") from exc
            finally:
                with stop.deferred():
                    self.safe_stop()
        return self.stats

    def safe_stop(self) -> None:
        """Command 0 V, disabled, and let it reach the node; never raises."""
        try:
            for _ in range(3):
                self._send(0.0, 0)
                self.clock.settle()
            self.stopped_safely = True
        except Exception as exc:  # the bus may be the thing that failed
            if self.stats.stop_reason == "completed":
                self.stats.stop_reason = f"could not command 0 V: {exc}"
        finally:
            if self.recorder is not None:
                self.recorder.close(statistics=self.stats.as_dict())
            if self.canlog is not None:
                self.canlog.close()

    def _run(self) -> None:
        ref = self.reference
        n = ref.size
        ahead = np.concatenate([ref[self.preview :], np.full(min(self.preview, n), ref[-1])])
        dt = self.clock.dt
        ff_step, fb = self.ff.step, self.fb
        fb_step = fb.step
        v_min, v_max, res = self.v_min, self.v_max, self.res
        q = self.codec.message("AmpCommand").get_signal_by_name("VoltageSetpoint").scale
        rec = self.recorder.write if self.recorder is not None else None
        stale_limit = self.stale_ticks
        t_start = np.zeros(n)
        t_done = np.zeros(n)
        t_begin = np.zeros(n)
        latency = np.zeros(n)
        executed = np.zeros(n, dtype=bool)
        fresh = np.zeros(n, dtype=bool)
        err = np.zeros(n)
        perf = time.perf_counter
        clock = self.clock
        stop = self._stop
        wd = self.watchdog
        wd_clipped = wd.clipped
        e_max = wd.error_bound
        # no garbage-collector pauses inside the loop: the tick allocates no reference cycles
        gc_was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        clock.start()
        age = 0
        clipped = 0
        frames0 = self.frames
        try:
            while True:
                k = clock.wait()
                if k >= n:
                    break
                if stop.signum is not None:
                    raise Interrupted(f"stopped by {signal_name(stop.signum)}; output at 0 V and disabled")
                t0 = perf()
                got = self._receive()
                age = 0 if got else age + 1
                if age > stale_limit:
                    raise StaleEncoder(
                        f"no valid encoder frame for {age} ticks ({age * dt * 1e3:.1f} ms); "
                        f"rejected so far: {dict(self.e2e.rejected)}"
                    )
                y = self.counts * res
                y_ref = ref[k]
                e = y_ref - y
                if e > e_max or e < -e_max:
                    wd.error(k, e)
                # without a fresh measurement the feedback holds its output; feedforward goes on
                u_fb = fb_step(e) if got else fb.u_prev
                fresh[k] = got
                u_ff = ff_step(ahead[k])
                u = u_ff + u_fb
                if not (u == u and abs(u) < math.inf):
                    raise NonFiniteValue(f"non-finite command at t={k * dt:.4f} s: u_ff={u_ff}, u_fb={u_fb}")
                if u > v_max:
                    u = v_max
                    fb.limit(u - u_ff)
                    clipped += 1
                    wd_clipped(k, 1)
                elif u < v_min:
                    u = v_min
                    fb.limit(u - u_ff)
                    clipped += 1
                    wd_clipped(k, -1)
                self._send(u, 1)
                u = round(u / q) * q  # the voltage as the frame carries it: what is recorded
                t1 = perf()
                t_start[k] = clock.t_tick
                t_done[k] = t1
                t_begin[k] = t0
                latency[k] = t1 - self.enc_arrival
                executed[k] = True
                err[k] = e
                if rec is not None:
                    rec(k * dt, u, y, y_ref, e, u_ff, u_fb)
        finally:
            if gc_was_enabled:
                gc.enable()
            gc.unfreeze()
            self.errors = np.where(executed, err, np.nan)  # per tick; NaN where a tick was missed
            self._finish_stats(t_start, t_begin, t_done, latency, executed, fresh, err, clipped, frames0)

    def _finish_stats(
        self, t_start, t_begin, t_done, latency, executed, fresh, err, clipped, frames0
    ) -> None:
        s = self.stats
        dt = self.clock.dt
        idx = np.flatnonzero(executed)
        s.ticks = int(idx.size)
        s.stale_ticks = int(np.count_nonzero(executed & ~fresh))
        s.missed = int(self.clock.missed)
        s.clipped = clipped
        s.rejected = dict(self.e2e.rejected)
        s.rejected_total = self.e2e.total_rejected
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
        lat = latency[idx] * 1e6
        s.latency_p50_us, s.latency_p99_us = _pct(lat, 50), _pct(lat, 99)
        sim_time = (idx[-1] - idx[0] + 1) * dt
        s.frames_per_s = float((self.frames - frames0) / sim_time)
        s.bus_load_pct = 100.0 * s.frames_per_s * FRAME_BITS / self.bitrate
        s.bus_load_worst_pct = 100.0 * s.frames_per_s * FRAME_BITS_WORST / self.bitrate
        # tracking error over the ticks with a fresh measurement (a held one is not a measurement)
        e = err[executed & fresh]
        if e.size == 0:
            return
        s.max_abs_error_m = float(np.max(np.abs(e)))
        s.rms_error_m = float(np.sqrt(np.mean(e * e)))


def _fault_name(codec: P.Codec, code: int) -> str:
    sig = codec.message("AmpStatus").get_signal_by_name("FaultCode")
    choices = sig.choices or {}
    return str(choices.get(code, "UNKNOWN"))

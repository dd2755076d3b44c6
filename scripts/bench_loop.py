#!/usr/bin/env python
"""The HIL loop against the simulated node on the virtual bus, in one run.

- real time at 1 kHz and 2 kHz (10 s each by default): achieved rate, missed-tick %, period jitter
  p50/p99/max, latency p50/p99, compute p99, CPU %;
- lock-step: ticks per second with every frame through the codec and the bus (N = 4);
- bus load at each rate against classic CAN at 1 Mbit/s (about 4 kHz for two 8-byte frames a tick).

Goals (issue 4): 1 kHz with at most 0.5 % missed and p99 jitter at most 100 us; 2 kHz with at most
1 % missed; lock-step at least 20,000 ticks/s.
"""

from __future__ import annotations

import argparse
import json
import time

from hil import trajectories
from hil.bus import BusConfig
from hil.experiment import Experiment, run
from hil.loop import FRAME_BITS
from hil.model import load_model


def measure(model, rate, seconds, realtime, channel):
    traj = trajectories.by_name("triangle", model, seconds)
    exp = Experiment(
        model, traj, rate=rate, duration=seconds, realtime=realtime, bus=BusConfig("virtual", channel)
    )
    c0, w0 = time.process_time(), time.perf_counter()
    res = run(exp)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    s = res.stats
    return s, cpu, wall


def main() -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each real-time run [s]")
    ap.add_argument("--lockstep-seconds", type=float, default=20.0, help="simulated time [s] at 1 kHz")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    model = load_model()
    out: dict = {"realtime": {}, "lockstep": {}, "bus": {}}
    for rate in (1000, 2000):
        s, cpu, wall = measure(model, rate, a.seconds, True, f"bench-rt-{rate}")
        out["realtime"][str(rate)] = {
            "rate_hz": s.rate_hz,
            "missed_pct": s.missed_pct,
            "jitter_p50_us": s.jitter_p50_us,
            "jitter_p99_us": s.jitter_p99_us,
            "jitter_max_us": s.jitter_max_us,
            "latency_p50_us": s.latency_p50_us,
            "latency_p99_us": s.latency_p99_us,
            "compute_p99_us": s.compute_p99_us,
            "cpu_pct": 100.0 * cpu / wall,
            "rms_error_m": s.rms_error_m,
        }
        out["bus"][str(rate)] = {
            "frames_per_s": s.frames_per_s,
            "load_pct": s.bus_load_pct,
            "load_worst_pct": s.bus_load_worst_pct,
        }
    s, cpu, wall = measure(model, 1000, a.lockstep_seconds, False, "bench-lockstep")
    out["lockstep"] = {
        "ticks_per_s": s.rate_hz,  # the loop itself, from the ticks' own timestamps
        "ticks_per_s_with_setup": s.ticks / wall,  # bus opening, handshake, kernel warm-up included
        "ticks": s.ticks,
        "wall_s": wall,
        "frames_per_tick": s.frames_per_s / 1000.0,
    }
    # classic CAN at 1 Mbit/s: the highest loop rate for the frames this loop moves per tick
    per_tick = out["lockstep"]["frames_per_tick"]
    out["bus"]["max_rate_hz_at_1Mbit"] = 1e6 / (per_tick * FRAME_BITS)
    out["goals"] = {
        "1k_missed<=0.5%": out["realtime"]["1000"]["missed_pct"] <= 0.5,
        "1k_jitter_p99<=100us": out["realtime"]["1000"]["jitter_p99_us"] <= 100,
        "2k_missed<=1%": out["realtime"]["2000"]["missed_pct"] <= 1.0,
        "lockstep>=20000/s": out["lockstep"]["ticks_per_s"] >= 20000,
    }
    print(json.dumps(out, indent=2) if a.json else out)
    return out


if __name__ == "__main__":
    main()

#!/usr/bin/env python
"""The HIL loop against the simulated node, in one run.

- real time at 1 kHz and 2 kHz (10 s each by default), node stepped in the loop's thread on the
  virtual bus: achieved rate, missed-tick %, period jitter p50/p99/max, latency p50/p99, compute
  p99, CPU %;
- ``process.1000``, ``process.2000``: the same with ``hil sim`` in another process over python-can's
  ``udp_multicast`` (the synchronised exchange across processes): completed, stale-tick %, missed %,
  jitter, host CPU %; ``process_loaded.1000`` with a second process spinning on one core
  (``--no-load`` skips it);
- lock-step: ticks per second with every frame through the codec and the bus (N = 4);
- bus load at each rate against classic CAN at 1 Mbit/s (about 4 kHz for two 8-byte frames a tick).

Goals (issue 4): 1 kHz with at most 0.5 % missed and p99 jitter at most 100 us; 2 kHz with at most
1 % missed; lock-step at least 20,000 ticks/s. Issue 10: across processes 1 and 2 kHz complete with
<= 0.1 % stale and <= 0.5 % missed ticks (idle machine), 1 kHz completes with one core loaded; host
CPU <= 25 % at 1 kHz and <= 40 % at 2 kHz with p99 jitter <= 50 us.

Real-time priority: where the kernel allows it (root, CAP_SYS_NICE), the loop's thread runs
SCHED_FIFO (``--rt-priority``, default 80) and ``hil sim`` one above it, as a rig would run them;
``--rt-priority 0`` measures them as ordinary tasks. The JSON says which (``rt_priority``).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import random
import subprocess
import sys
import time

from hil import trajectories
from hil.bus import BusConfig
from hil.clocks import permitted_rt_priority
from hil.experiment import Experiment, run
from hil.loop import FRAME_BITS
from hil.model import load_model


def measure(model, rate, seconds, realtime, channel, priority=None):
    traj = trajectories.by_name("triangle", model, seconds)
    exp = Experiment(
        model,
        traj,
        rate=rate,
        duration=seconds,
        realtime=realtime,
        bus=BusConfig("virtual", channel),
        rt_priority=priority if realtime else None,
    )
    c0, w0 = time.process_time(), time.perf_counter()
    res = run(exp, raise_errors=False)  # a stop is a figure too (its reason is reported)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    s = res.stats
    return s, cpu, wall


def machine_baseline(seconds: float, priority=None) -> dict:
    """What the machine gives any loop: a plain 1 ms sleep to absolute deadlines (1 ns timer
    slack, the loop's own ``rt_priority``), no CAN, no work. Its overshoot bounds the loop's
    jitter from below; its stalls are the ones the stale limit must ride out. With it, the
    interpreter's own speed (a 10M-addition loop, ``python_loop_10M_s``): the lock-step rate is
    bound by it, so rates from two machines compare only beside it."""
    import numpy as np

    from hil.clocks import precise_sleep, rt_priority

    over = []
    with rt_priority(priority):
        precise_sleep()
        t0 = time.perf_counter()
        for k in range(1, int(seconds * 1000) + 1):
            deadline = t0 + k * 1e-3
            left = deadline - time.perf_counter()
            if left > 0:
                time.sleep(left)
            over.append(time.perf_counter() - deadline)
    o = np.array(over) * 1e6
    t0 = time.perf_counter()
    acc = 0
    for i in range(10_000_000):  # the interpreter's speed, to compare lock-step rates across machines
        acc += i
    python_s = time.perf_counter() - t0
    return {
        "python_loop_10M_s": python_s,
        "sleep_overshoot_p50_us": float(np.percentile(o, 50)),
        "sleep_overshoot_p99_us": float(np.percentile(o, 99)),
        "sleep_overshoot_p999_us": float(np.percentile(o, 99.9)),
        "sleep_overshoot_max_us": float(o.max()),
        "stalls_over_3ms": int(np.count_nonzero(o > 3000)),
        "seconds": seconds,
    }


def _spin(stop) -> None:
    while not stop.is_set():
        pass


def measure_process(model, rate, seconds, load=False, priority=None) -> dict:
    """The loop against ``hil sim`` in another process over udp_multicast (own group and port);
    with ``priority``, the loop's thread SCHED_FIFO at it and the node's one above."""
    channel = f"239.76.{random.randrange(1, 255)}.{random.randrange(1, 255)}"
    port = random.randrange(20000, 60000)
    env = {
        **os.environ,
        "CAN_CONFIG": json.dumps({"interface": "udp_multicast", "port": port, "hop_limit": 0}),
    }
    cmd = [sys.executable, "-c", "import sys; from hil.cli import main; sys.exit(main())"]
    cmd += ["sim", "--interface", "udp_multicast", "--channel", channel]
    if priority:
        cmd += ["--rt-priority", str(priority + 1)]
    sim = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    sim.stderr.readline()
    hog = stop = None
    if load:
        stop = multiprocessing.Event()
        hog = multiprocessing.Process(target=_spin, args=(stop,), daemon=True)
        hog.start()
    old = os.environ.get("CAN_CONFIG")
    os.environ["CAN_CONFIG"] = env["CAN_CONFIG"]
    try:
        traj = trajectories.by_name("triangle", model, seconds)
        exp = Experiment(
            model,
            traj,
            rate=rate,
            duration=seconds,
            bus=BusConfig("udp_multicast", channel),
            rt_priority=priority,
        )
        c0, w0 = time.process_time(), time.perf_counter()
        res = run(exp, raise_errors=False)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    finally:
        if old is None:
            os.environ.pop("CAN_CONFIG", None)
        else:
            os.environ["CAN_CONFIG"] = old
        if hog is not None:
            stop.set()
            hog.join(2)
        sim.terminate()
        sim.wait(5)
        sim.stderr.close()
    s = res.stats
    n = s.ticks + s.missed
    return {
        "completed": s.stop_reason == "completed",
        "stop_reason": s.stop_reason,
        "ticks": s.ticks,
        "stale_pct": 100.0 * s.stale_ticks / max(1, s.ticks),
        "missed_pct": 100.0 * s.missed / max(1, n),
        "rejected": s.rejected,
        "jitter_p99_us": s.jitter_p99_us,
        "jitter_max_us": s.jitter_max_us,
        "latency_p99_us": s.latency_p99_us,
        "compute_p50_us": s.compute_p50_us,  # the tick's own work: receive, compute, send
        "compute_p99_us": s.compute_p99_us,
        "answer_p50_us": s.answer_p50_us,  # command sent to its answer's arrival
        "answer_p99_us": s.answer_p99_us,
        "cpu_pct": s.cpu_pct,  # host process over the ticks (start-up and handshake excluded)
        "cpu_pct_whole_run": 100.0 * cpu / wall,  # bus opening, JIT warm-up and handshake included
        "rms_error_m": s.rms_error_m,
    }


def main() -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each real-time run [s]")
    ap.add_argument("--lockstep-seconds", type=float, default=20.0, help="simulated time [s] at 1 kHz")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-load", action="store_true", help="skip the run with one core loaded")
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=80,
        help="SCHED_FIFO priority of the loop (the node one above) where permitted; 0: none",
    )
    a = ap.parse_args()
    model = load_model()
    # not permitted here: measured as ordinary tasks, and the JSON says so
    prio = permitted_rt_priority(a.rt_priority or None)
    out: dict = {"rt_priority": prio, "realtime": {}, "process": {}, "lockstep": {}, "bus": {}}
    out["machine"] = machine_baseline(min(10.0, a.seconds), prio)
    for rate in (1000, 2000):
        out["process"][str(rate)] = measure_process(model, rate, a.seconds, priority=prio)
    if not a.no_load:
        out["process_loaded"] = {"1000": measure_process(model, 1000, a.seconds, load=True, priority=prio)}
    for rate in (1000, 2000):
        s, cpu, wall = measure(model, rate, a.seconds, True, f"bench-rt-{rate}", priority=prio)
        out["realtime"][str(rate)] = {
            "completed": s.stop_reason == "completed",
            "stop_reason": s.stop_reason,
            "rate_hz": s.rate_hz,
            "missed_pct": s.missed_pct,
            "jitter_p50_us": s.jitter_p50_us,
            "jitter_p99_us": s.jitter_p99_us,
            "jitter_max_us": s.jitter_max_us,
            "latency_p50_us": s.latency_p50_us,
            "latency_p99_us": s.latency_p99_us,
            "compute_p99_us": s.compute_p99_us,
            "cpu_pct": s.cpu_pct,
            "cpu_pct_whole_run": 100.0 * cpu / wall,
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
    p1, p2 = out["process"]["1000"], out["process"]["2000"]
    out["goals"].update(
        {
            "process_1k_2k_complete_stale<=0.1%_missed<=0.5%": all(
                p["completed"] and p["stale_pct"] <= 0.1 and p["missed_pct"] <= 0.5 for p in (p1, p2)
            ),
            "process_1k_loaded_completes": out.get("process_loaded", {}).get("1000", {}).get("completed"),
            "process_1k_cpu<=25%_jitter_p99<=50us": p1["cpu_pct"] <= 25 and p1["jitter_p99_us"] <= 50,
            "process_2k_cpu<=40%_jitter_p99<=50us": p2["cpu_pct"] <= 40 and p2["jitter_p99_us"] <= 50,
        }
    )
    print(json.dumps(out, indent=2) if a.json else out)
    return out


if __name__ == "__main__":
    main()

#!/usr/bin/env python
"""Soak: lock-step and real-time loops with random faults, one after another, for N minutes.

Each run is checked against the documented behaviour: its stop reason is the one its fault calls
for (a tolerated fault completes; a frozen, silent or lost encoder is a stale encoder; an amplifier
fault, an unstable controller and SIGTERM stop with their names), the node ends at 0 V and disabled,
and the sidecar says the run finished with that reason. Reports ticks, stops by reason, RSS growth
(after a warm-up), open file descriptors and threads.

Goal (issue 12, at 10 minutes): RSS growth <= 5 MB, no file-descriptor or thread leak, no run that
broke the documented behaviour.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

from firmware_sim.faults import FaultConfig
from hil import trajectories
from hil.bus import BusConfig
from hil.experiment import Experiment, run
from hil.model import load_model
from hil.protocol import STATE_ENABLED
from hil.signals import STOP

# fault -> the stop reasons it may give (prefixes). The simulated node answers within the tick
# that steps it, so any delay makes every answer late, and a late answer is never used (the
# synchronised exchange): refused at the handshake, or a stale encoder once running
CASES = {
    "none": ("", "completed"),
    "drop": ("drop=0.02", "completed"),
    "corrupt": ("corrupt=0.02", "completed"),
    "late": ("delay=0.002,jitter=0.0005", ("NodeNotFound", "StaleEncoder")),
    "freeze": ("freeze_at={t}", "StaleEncoder"),
    "silent": ("silent_at={t}", "StaleEncoder"),
    "signal_lost": ("signal_lost_at={t}", "StaleEncoder"),
    "amp_fault": ("amp_fault_at={t}", "AmplifierFault"),
    "unstable": ("", "Unstable"),
    "sigterm": ("", "interrupted: SIGTERM"),
}


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def one_run(rng: random.Random, model, hot, folder: Path, i: int) -> dict:
    case = rng.choice(sorted(CASES))
    realtime = case == "sigterm" or rng.random() < 0.3
    duration = rng.uniform(0.3, 1.0) if realtime else rng.uniform(0.5, 3.0)
    spec, expect = CASES[case]
    faults = FaultConfig.parse(spec.format(t=round(duration * rng.uniform(0.2, 0.8), 3))) if spec else None
    record = folder / "soak.csv"
    exp = Experiment(
        hot if case == "unstable" else model,
        trajectories.by_name("triangle", model, duration),
        duration=duration,
        realtime=realtime,
        bus=BusConfig("virtual", f"soak-{i % 4}"),
        sim_model=model,
        record=record,
        faults=faults,
        seed=i,
    )
    timer = None
    if case == "sigterm":
        timer = threading.Timer(0.3 * duration, os.kill, (os.getpid(), signal.SIGTERM))
    STOP.signum = None  # a late signal of the last run must not stop this one
    if timer is not None:
        timer.start()
    res = run(exp, raise_errors=False)
    if timer is not None:
        timer.cancel()
        timer.join()
    side = json.loads(record.with_suffix(".json").read_text())
    reason = res.stats.stop_reason
    problems = []
    if not reason.startswith(expect):  # str.startswith takes a tuple of prefixes too
        problems.append(f"stop reason {reason!r}, expected {expect!r}")
    if res.node.v_out != 0.0 or res.node.state == STATE_ENABLED:
        problems.append("output not at 0 V and disabled")
    if not side.get("finished") or side["statistics"]["stop_reason"] != reason:
        problems.append("sidecar does not tell the stop")
    if (expect == "completed") != (res.error is None):  # completed, and only then, without an error
        problems.append(f"error {res.error!r} with stop reason {reason!r}")
    return {
        "case": case,
        "clock": "realtime" if realtime else "lockstep",
        "ticks": res.stats.ticks,
        "reason": reason.split(":")[0] if not reason.startswith("interrupted") else reason,
        "problems": problems,
    }


def main() -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rng = random.Random(a.seed)
    model = load_model()
    hot = replace(model, controller=replace(model.controller, beta=model.controller.beta * 1000))
    runs, stops, ticks, bad = 0, {}, 0, []
    by_clock = {"lockstep": 0, "realtime": 0}
    with tempfile.TemporaryDirectory() as d, STOP.installed(), STOP.deferred():
        folder = Path(d)
        for i in range(12):  # warm-up: kernels compiled, caches filled, before the baseline
            one_run(rng, model, hot, folder, i)
        rss0, fds0, thr0 = rss_mb(), open_fds(), threading.active_count()
        t_end = time.monotonic() + 60.0 * a.minutes
        while time.monotonic() < t_end:
            r = one_run(rng, model, hot, folder, runs)
            runs += 1
            ticks += r["ticks"]
            by_clock[r["clock"]] += 1
            stops[r["reason"]] = stops.get(r["reason"], 0) + 1
            if r["problems"]:
                bad.append({k: r[k] for k in ("case", "clock", "problems")})
        rss1, fds1, thr1 = rss_mb(), open_fds(), threading.active_count()
    out = {
        "minutes": a.minutes,
        "runs": runs,
        "runs_by_clock": by_clock,
        "ticks": ticks,
        "stops_by_reason": dict(sorted(stops.items())),
        "rss_mb_start": round(rss0, 2),
        "rss_mb_end": round(rss1, 2),
        "rss_growth_mb": round(rss1 - rss0, 2),
        "open_fds_start": fds0,
        "open_fds_end": fds1,
        "threads_start": thr0,
        "threads_end": thr1,
        "violations": bad[:20],
        "violations_total": len(bad),
    }
    out["goals"] = {
        "rss_growth<=5MB": out["rss_growth_mb"] <= 5.0,
        "no_fd_leak": fds1 <= fds0,
        "no_thread_leak": thr1 <= thr0,
        "every_stop_as_documented": not bad,
    }
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            print(f"{k}: {v}")
    return out


if __name__ == "__main__":
    main()

#!/usr/bin/env python
"""A stage of several axes in one loop (issue 35), in one run.

- ``lockstep``: ticks per second of the one-axis loop (``hil.experiment.run``) and of stages of
  1, 2 and 3 axes (``hil.stage_run.run_stage``), every frame through the codec and the virtual
  bus, the simulated nodes in this process (median of 3 runs of 10,000 ticks); CPU per tick;
- ``process``: 1 kHz in real time with ``hil sim`` in another process over ``udp_multicast``
  (hop limit 0: this machine only), one axis, then the same stage of 3 axes: completed, stale
  ticks, missed ticks, the host's CPU per tick (all of it, and without the clock's spinning to
  the deadlines: CPU that does no work, adaptive, up to 0.2 of the period whatever the axes);
  ``process_rt`` the same with the loop's thread and the node process SCHED_FIFO (where
  permitted: as a rig runs them);
- ``raster``: a raster scan on the XY stage with 2 % coupling: each axis's RMS error alone (no
  coupling), coupled with the coupling's inverse in the feedforward, and coupled without it.

Goals (issue 35): 3 axes across processes complete with stale ticks at most 2x the one-axis
figure of the same run; host CPU per tick from 1 to 3 axes at most 1.5x; lock-step with 3 axes at
least half the one-axis loop's ticks per second; raster with the coupling compensated within 1.1x
of the axes alone (and, without it, within 1.5x: recorded, a coupled stage's tuned axes).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hil.bus import BusConfig
from hil.experiment import Experiment, run
from hil.model import load_model
from hil.scans import raster
from hil.stage import Stage, single
from hil.stage_run import StageRun, run_stage
from hil.trajectories import by_name

AXES3 = ("x", "y", "z")
RT_PRIORITY = 50  # SCHED_FIFO of the loop and of the node process in the runs "as a rig"
COUPLING = 0.02


def stage_of(n: int, coupling: float = COUPLING) -> Stage:
    m = load_model()
    names = AXES3[:n]
    c = np.full((n, n), coupling)
    np.fill_diagonal(c, 0.0)
    return Stage({a: m for a in names}, {a: i for i, a in enumerate(names)}, c, f"<{n} axes>")


def stage_toml(n: int, coupling: float = COUPLING) -> str:
    """The stage of ``n`` axes as a model file (for ``hil sim`` in another process)."""
    return stage_of(n, coupling).to_toml()


def lockstep(seconds: float = 10.0, repeats: int = 3) -> dict:
    """Each loop run once to warm up, then the loops in turn ``repeats`` times (a machine whose
    speed drifts during the benchmark shifts every loop alike): the median of each."""
    m = load_model()
    tri = by_name("triangle", m, seconds)
    loops = {"one_axis_loop": lambda: run(Experiment(m, tri, duration=seconds)).stats.ticks}
    for n in (1, 2, 3):
        st = stage_of(n) if n > 1 else single(m)
        loops[f"stage_{n}"] = lambda st=st: (
            run_stage(StageRun(st, {a: tri for a in st.names}, duration=seconds)).stats.ticks
        )
    rates: dict[str, list[float]] = {k: [] for k in loops}
    cpus: dict[str, list[float]] = {k: [] for k in loops}
    for fn in loops.values():
        fn()  # warm-up: imports, compiled kernels, caches
    for _ in range(repeats):
        for k, fn in loops.items():
            c0, w0 = time.process_time(), time.perf_counter()
            ticks = fn()
            rates[k].append(ticks / (time.perf_counter() - w0))
            cpus[k].append((time.process_time() - c0) / ticks * 1e6)
    out: dict = {
        k: {"ticks_per_s": statistics.median(rates[k]), "cpu_us_per_tick": statistics.median(cpus[k])}
        for k in loops
    }
    out["stage_3_over_one_axis_loop"] = out["stage_3"]["ticks_per_s"] / out["one_axis_loop"]["ticks_per_s"]
    return out


def _serve(model_file: Path, channel: str, env: dict, priority: int | None = None) -> subprocess.Popen:
    cmd = [sys.executable, "-c", "import sys; from hil.cli import main; sys.exit(main())"]
    cmd += ["sim", "--interface", "udp_multicast", "--channel", channel, "--model", str(model_file)]
    if priority is not None:
        cmd += ["--rt-priority", str(priority)]
    p = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    p.stderr.readline()  # the line it prints once its bus is open
    return p


def process(seconds: float = 10.0, priority: int | None = None) -> dict:
    """1 kHz across processes (own group and port, hop limit 0): one axis, then 3 axes; with
    ``priority``, the loop's thread and the simulator's SCHED_FIFO at that priority."""
    m = load_model()
    tri = by_name("triangle", m, seconds)
    out: dict = {}
    channel = f"239.76.{random.randrange(1, 255)}.{random.randrange(1, 255)}"
    port = random.randrange(20000, 60000)
    env = {
        **os.environ,
        "CAN_CONFIG": json.dumps({"interface": "udp_multicast", "port": port, "hop_limit": 0}),
    }
    old = os.environ.get("CAN_CONFIG")
    os.environ["CAN_CONFIG"] = env["CAN_CONFIG"]
    bus = BusConfig("udp_multicast", channel)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            d = Path(tmp)
            one, three = d / "one.toml", d / "three.toml"
            one.write_text(m.to_toml())
            three.write_text(stage_toml(3))
            for name, path in (("one_axis", one), ("three_axes", three)):
                p = _serve(path, channel, env, priority)
                try:
                    if name == "one_axis":
                        exp = Experiment(m, tri, duration=seconds, bus=bus, rt_priority=priority)
                        s = run(exp, raise_errors=False).stats
                    else:
                        st = stage_of(3)
                        sr = StageRun(
                            st, {a: tri for a in st.names}, duration=seconds, bus=bus, rt_priority=priority
                        )
                        s = run_stage(sr, raise_errors=False).stats
                finally:
                    p.terminate()
                    p.wait(10)
                    p.stderr.close()
                ticks = max(1, s.ticks)
                out[name] = {
                    "completed": s.stop_reason == "completed",
                    "stop_reason": s.stop_reason,
                    "ticks": s.ticks,
                    "stale_pct": 100.0 * s.stale_ticks / ticks,
                    "missed_pct": s.missed_pct,
                    # the host process over the ticks (start-up and handshake excluded)
                    "cpu_us_per_tick": s.cpu_pct / 100.0 * 1e6 / m.controller.rate,
                    # the same without the clock's spinning to each deadline (CPU doing no work,
                    # adaptive: up to 0.2 of the period whatever the axes)
                    "work_cpu_us_per_tick": (s.cpu_pct - s.spin_pct) / 100.0 * 1e6 / m.controller.rate,
                    "spin_us_per_tick": s.spin_pct / 100.0 * 1e6 / m.controller.rate,
                    "jitter_p99_us": s.jitter_p99_us,
                    "compute_p50_us": s.compute_p50_us,
                    "bus_load_pct": s.bus_load_pct,
                }
                if name == "three_axes":
                    axes = getattr(s, "axes", {})
                    out[name]["axes"] = axes
                    # the stage's stale ticks are those any axis was stale in; each axis's own
                    # share, the worst of them, is the figure comparable with one axis's
                    out[name]["worst_axis_stale_pct"] = max(
                        (100.0 * v["stale_ticks"] / ticks for v in axes.values()), default=0.0
                    )
    finally:
        if old is None:
            os.environ.pop("CAN_CONFIG", None)
        else:
            os.environ["CAN_CONFIG"] = old
    a, b = out["one_axis"], out["three_axes"]
    out["cpu_three_over_one"] = b["cpu_us_per_tick"] / a["cpu_us_per_tick"] if a["cpu_us_per_tick"] else None
    w1, w3 = a["work_cpu_us_per_tick"], b["work_cpu_us_per_tick"]
    out["work_cpu_three_over_one"] = w3 / w1 if w1 > 0 else None
    return out


def raster_case(seconds: float = 4.0) -> dict:
    st = stage_of(2)
    tri = by_name("triangle", st.axes["x"], seconds)
    span = (float(tri.y.min()), float(tri.y.max()))
    tx, ty = raster(span, span, line_time=0.5, duration=seconds)
    trajs = {"x": tx, "y": ty}
    free = st.without_coupling()
    figs = {
        "alone": run_stage(StageRun(free, trajs, duration=seconds, sim_stage=free)),
        "compensated": run_stage(StageRun(st, trajs, duration=seconds)),
        "uncompensated": run_stage(StageRun(st, trajs, duration=seconds, decouple=False)),
    }
    # tuned: Procedure 2 on the coupled stage (every axis in the same experiments, from 3x the
    # weights), against each axis tuned alone on an uncoupled stage; both then scan the raster
    from hil.stage_tuning import tune_stage

    with tempfile.TemporaryDirectory() as tmp:
        for key, rig, dec in (
            ("tuned_alone", free, True),
            ("tuned_compensated", st, True),
            ("tuned_uncompensated", st, False),
        ):
            found = tune_stage(rig, Path(tmp) / key, mode="auto", decouple=dec)
            tuned = Stage(
                {a: _with_weights(rig.axes[a], found.results[a]) for a in rig.names},
                dict(rig.node_ids),
                rig.coupling.copy(),
                key,
            )
            figs[key] = run_stage(StageRun(tuned, trajs, duration=seconds, sim_stage=rig, decouple=dec))
            figs[key].experiments = found.experiments  # type: ignore[attr-defined]
    out: dict = {k: {a: v.stats.axes[a]["rms_error_m"] for a in st.names} for k, v in figs.items()}
    out["compensated_over_alone"] = max(out["compensated"][a] / out["alone"][a] for a in st.names)
    out["uncompensated_over_alone"] = max(out["uncompensated"][a] / out["alone"][a] for a in st.names)
    out["tuned_compensated_over_tuned_alone"] = max(
        out["tuned_compensated"][a] / out["tuned_alone"][a] for a in st.names
    )
    out["tuned_uncompensated_over_tuned_alone"] = max(
        out["tuned_uncompensated"][a] / out["tuned_alone"][a] for a in st.names
    )
    out["tuning_stage_experiments"] = {
        k: figs[k].experiments for k in ("tuned_alone", "tuned_compensated", "tuned_uncompensated")
    }
    return out


def _with_weights(model, result):
    from dataclasses import replace

    return replace(model, thresholds=list(result.thresholds), weights=list(result.weights))


def main() -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="each run across processes [s]")
    ap.add_argument("--no-process", action="store_true", help="skip the runs across processes")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    result: dict = {"lockstep": lockstep(), "raster": raster_case()}
    if not a.no_process:
        result["process"] = process(a.seconds)
        from hil.clocks import permitted_rt_priority

        prio = permitted_rt_priority(RT_PRIORITY)
        if prio is not None:  # as a rig runs: the loop's thread and the node's SCHED_FIFO
            result["process_rt"] = process(a.seconds, prio)
    goals = {
        "lockstep_3_axes>=0.5x_one_axis": result["lockstep"]["stage_3_over_one_axis_loop"] >= 0.5,
        "raster_compensated<=1.1x_alone": result["raster"]["compensated_over_alone"] <= 1.1,
        "raster_uncompensated<=1.5x_alone": result["raster"]["uncompensated_over_alone"] <= 1.5,
        "raster_tuned_compensated<=1.1x_tuned_alone": result["raster"]["tuned_compensated_over_tuned_alone"]
        <= 1.1,
        "raster_tuned_uncompensated<=1.5x_tuned_alone": result["raster"][
            "tuned_uncompensated_over_tuned_alone"
        ]
        <= 1.5,
    }
    for key in ("process", "process_rt"):
        if key not in result:
            continue
        pr = result[key]
        goals[f"{key}_3_axes_completed"] = pr["three_axes"]["completed"]
        goals[f"{key}_stale<=2x_one_axis"] = pr["three_axes"]["stale_pct"] <= 2 * pr["one_axis"]["stale_pct"]
        goals[f"{key}_worst_axis_stale<=2x_one_axis"] = (
            pr["three_axes"]["worst_axis_stale_pct"] <= 2 * pr["one_axis"]["stale_pct"]
        )
        goals[f"{key}_cpu_per_tick<=1.5x"] = (pr["cpu_three_over_one"] or 0.0) <= 1.5
        goals[f"{key}_work_cpu_per_tick<=1.5x"] = (pr["work_cpu_three_over_one"] or 0.0) <= 1.5
    result["goals"] = goals
    result["machine"] = {"cores": os.cpu_count(), "load_average_1min": os.getloadavg()[0]}
    if a.json:
        print(json.dumps(result, indent=2))
    else:
        for k, v in result.items():
            print(k, v)
    return result


if __name__ == "__main__":
    main()

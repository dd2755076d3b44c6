"""``hil run --model STAGE.toml``: every axis of a stage in one loop (``hil.stage_run``)."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from hil import validate as V
from hil.cli.common import announce, bus_config

# options of ``hil run`` that one axis has and a stage does not (yet): refused by name
SINGLE_AXIS_ONLY = {
    "demag": "--demag",
    "ff_off": "--ff-off",
    "sim_model": "--sim-model",
    "fault": "--fault",
    "plot": "--plot",
    "allow_worse_model": "--allow-worse-model",
    "no_status": "--no-status",
}


def main(a: argparse.Namespace) -> int:
    from hil import trajectories
    from hil.errors import BadInput
    from hil.files import check_outputs
    from hil.recording import sidecar_path
    from hil.safety import RAIL_SHARE, reach_problem
    from hil.scans import PLANAR, lead_in, planar
    from hil.stage import load_stage
    from hil.stage_run import StageRun, axis_record_path, run_stage

    stage = load_stage(a.model)
    for key, flag in SINGLE_AXIS_ONLY.items():
        value = getattr(a, key, None)
        if value not in (None, False, 0, ()):
            raise BadInput(
                f"{flag}: not available for a stage of several axes ({a.model}); run its axes apart"
            )
    names = stage.names
    rate = a.rate if a.rate is not None else stage.axes[names[0]].controller.rate
    csv_traj = a.trajectory not in (*trajectories.BUILT_IN, *PLANAR)
    if a.duration is not None:
        duration = a.duration
    elif csv_traj:  # a CSV trajectory runs its own length, as on one axis
        duration = trajectories.from_csv(a.trajectory).duration
    else:
        duration = 4.0
    bus = bus_config(a)
    from hil.clocks import check_rt_priority

    check_rt_priority(a.rt_priority)  # refused before the bus opens; None: nothing asked
    V.check_run(rate, duration, realtime=a.realtime or not bus.is_virtual, bitrate=bus.nominal_bitrate)
    records = {ax: axis_record_path(a.record, ax) for ax in names} if a.record else {}
    outs = {f"--record ({ax})": p for ax, p in records.items()}
    outs |= {f"the recording's sidecar ({ax})": sidecar_path(p) for ax, p in records.items()}
    check_outputs({**outs, "--log": a.log}, {"--model": a.model}, force=a.force)
    trajs: dict[str, trajectories.Trajectory] = {}
    if a.trajectory in PLANAR:
        if len(names) < 2:
            raise BadInput(f"--trajectory {a.trajectory}: a path of two axes, the stage has {names[0]} alone")
        spans = []
        for ax in names[:2]:
            tri = trajectories.by_name("triangle", stage.axes[ax], duration)
            # from its first peak on: a unipolar axis's triangle turns above 0 (0 needs a negative
            # voltage once the actuator has moved), so the path keeps to where it turns
            peak = int(np.argmax(tri.y))
            spans.append((float(tri.y[peak:].min()), float(tri.y.max())))
        px, py = planar(a.trajectory, spans[0], spans[1], duration)
        if px.y[0] or py.y[0]:  # a path that starts away from rest: led in from it, both axes alike
            px, py = lead_in(px), lead_in(py)
        trajs[names[0]], trajs[names[1]] = px, py
    else:
        for ax in names:  # the same shape on every axis, each within its own reach
            trajs[ax] = trajectories.by_name(a.trajectory, stage.axes[ax], duration)
    if not a.allow_saturation and not a.no_ff:
        from hil.stage_run import decoupled_reach_problem

        sampled = {ax: tr.sample(1.0 / rate, duration) for ax, tr in trajs.items()}
        problem = decoupled_reach_problem(stage, sampled, 1.0 / rate)
        if problem is not None:
            raise BadInput(f"--trajectory {a.trajectory}: {problem}; --allow-saturation runs it anyway")
        for ax, tr in trajs.items():
            problem = reach_problem(stage.axes[ax], tr.sample(1.0 / rate, duration), 1.0 / rate)
            if problem is not None:
                raise BadInput(
                    f"--trajectory {a.trajectory}, axis {ax}: {problem}; --allow-saturation runs it anyway"
                )
    sr = StageRun(
        stage,
        trajs,
        rate=rate,
        duration=duration,
        bus=bus,
        realtime=True if a.realtime else None,
        record=a.record,
        log=a.log,
        stale_ticks=a.stale_ticks,
        rail_share=None if a.allow_saturation else RAIL_SHARE,
        rt_priority=a.rt_priority,
        use_feedforward=not a.no_ff,
        meta={"command": " ".join(sys.argv)},
    )
    announce("run", bus)
    res = run_stage(sr, raise_errors=False)
    stats = res.stats.as_dict()
    if a.json:
        print(json.dumps({**stats, "records": {k: str(v) for k, v in res.records.items()}}, indent=2))
    elif not stats["ticks"]:
        print("0 ticks: the loop did not start")
    else:
        per = ", ".join(
            f"{ax} (node {v['node_id']}) max |e| {v['max_abs_error_m'] * 1e9:.2f} nm, "
            f"rms {v['rms_error_m'] * 1e9:.2f} nm"
            + (f", {v['stale_ticks']} stale" if v["stale_ticks"] else "")
            for ax, v in stats.get("axes", {}).items()
        )
        coupled = "coupling compensated" if (not a.no_ff and stage.coupling.any()) else ""
        print(
            f"{stats['ticks']} ticks of {len(names)} axes at {stats['rate_hz']:.1f} Hz, missed "
            f"{stats['missed_pct']:.2f} %: {per}"
            + (f"; {coupled}" if coupled else "")
            + (f"; recordings {', '.join(str(p) for p in res.records.values())}" if res.records else "")
        )
    clipped = {ax: v.get("clipped", 0) for ax, v in stats.get("axes", {}).items() if v.get("clipped")}
    if clipped:
        print(
            "hil run: warning: the command was clipped at the amplifier's range: "
            + ", ".join(f"axis {ax} in {n} ticks" for ax, n in clipped.items()),
            file=sys.stderr,
        )
    if res.error is not None:
        print(f"hil run: stopped: {type(res.error).__name__}: {res.error}", file=sys.stderr)
        return 1
    return 0

"""``hil learn``: iterative learning control over CAN for a repeated trajectory."""

from __future__ import annotations

import json
import sys

from hil import validate as V
from hil.cli.common import (
    WORSE_HELP,
    announce,
    bus_args,
    bus_config,
    check_worse_model,
    expected_load_warning,
    rt_args,
    warn,
)
from hil.model import load_model


def add_parser(sub) -> None:
    t = sub.add_parser("learn", help="iterative learning control for a trajectory that repeats (ILC)")
    t.add_argument("--model", help="host model file: feedforward, controller, amplifier, encoder")
    t.add_argument("--sim-model", help="the simulated actuator on the virtual bus (default: --model)")
    t.add_argument("--trajectory", default="triangle", help="triangle (default), staircase, step or FILE.csv")
    t.add_argument("--duration", type=V.positive, default=4.0, help="length of one iteration [s] (default 4)")
    t.add_argument("--iterations", type=V.positive_int, default=10, help="learning iterations (default 10)")
    t.add_argument("--kind", choices=["p", "model"], default="p", help="P-type (default) or model-based")
    t.add_argument("--gain", type=V.positive, default=0.5, help="learning gain on the error, (0, 2] (0.5)")
    t.add_argument(
        "--lead",
        type=V.nonnegative_int,
        help="the rig's delay [ticks] beyond the loop's one (default: estimated from the first run)",
    )
    t.add_argument("--q-hz", type=V.positive, default=100.0, help="the Q filter's cut-off [Hz] (default 100)")
    t.add_argument("--rate", type=V.rate, help="loop rate [Hz] (default: the model's controller rate)")
    t.add_argument(
        "--out",
        type=V.path,
        default="learning",
        help="folder for the recordings, tuning.json and the figure ilc_rms.png (created; its parent must "
        "exist; an existing one only when empty)",
    )
    t.add_argument("--allow-worse-model", action="store_true", help=WORSE_HELP)
    t.add_argument("--force", action="store_true", help="write into a non-empty --out folder")
    t.add_argument("--no-progress", action="store_true", help="no progress lines")
    t.add_argument("--json", action="store_true", help="print the figures per iteration as JSON")
    rt_args(t)
    bus_args(t)
    t.set_defaults(fn=main)


def main(a) -> int:
    from hil import trajectories
    from hil.compensation.ilc import check_settings, learn
    from hil.files import check_outputs

    model = load_model(a.model)
    check_worse_model(model, a.allow_worse_model)
    sim_model = load_model(a.sim_model) if a.sim_model else model
    rate = a.rate if a.rate is not None else model.controller.rate
    check_settings(a.iterations, a.gain, a.lead or 0, a.q_hz, rate, a.kind, a.duration)
    bus = bus_config(a)
    V.check_run(rate, a.duration, realtime=not bus.is_virtual, bitrate=bus.nominal_bitrate)
    traj_file = a.trajectory if a.trajectory not in ("triangle", "staircase", "step") else None
    check_outputs(
        {"--out": a.out},
        {"--model": a.model, "--sim-model": a.sim_model, "--trajectory": traj_file},
        folders=("--out",),
        force=a.force,
    )
    if traj_file is not None:
        from hil.files import check_text

        check_text(traj_file, "--trajectory", "CSV trajectory text file")
    from hil.clocks import check_rt_priority

    check_rt_priority(a.rt_priority)
    traj = trajectories.by_name(a.trajectory, model, a.duration)
    from hil.errors import BadInput
    from hil.safety import feedforward_problem, reach_problem

    sampled = traj.sample(1.0 / rate, a.duration)
    problem = reach_problem(model, sampled, 1.0 / rate)
    if problem is not None:  # as hil run: known before the first iteration, nothing is driven
        raise BadInput(f"--trajectory {a.trajectory}: {problem}")
    from hil.experiment import make_feedforward

    base = make_feedforward(model, dt=1.0 / rate) if model.effects else None
    problem = feedforward_problem(base, sampled, 1.0 / rate)
    if problem is not None:
        raise BadInput(f"--model {a.model}: {problem} on --trajectory {a.trajectory}")
    announce("learn", bus)
    warn("learn", expected_load_warning(rate, bus, status=not bus.is_virtual))

    def progress(j: int, rms: float, mx: float) -> None:
        if not a.no_progress:
            print(
                f"hil learn: iteration {j}/{a.iterations}: rms {rms * 1e9:.2f} nm, max |e| {mx * 1e9:.2f} nm",
                file=sys.stderr,
            )

    res = learn(
        model,
        traj,
        a.out,
        iterations=a.iterations,
        gain=a.gain,
        lead=a.lead,
        q_hz=a.q_hz,
        kind=a.kind,
        rate=rate,
        bus=bus,
        sim_model=sim_model,
        progress=False,
        callback=progress,
    )
    out = {**res.as_dict(), "out": str(a.out)}
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        print(
            f"{a.iterations} iterations: rms {res.rms[0] * 1e9:.2f} nm -> {res.rms[-1] * 1e9:.2f} nm, "
            f"max |e| {res.max_abs[0] * 1e9:.2f} nm -> {res.max_abs[-1] * 1e9:.2f} nm; figure {res.plot}"
        )
    if any(res.clipped):  # as hil run says it: the amplifier's range, not the learning, was the limit
        amp = model.amplifier
        print(
            "hil learn: warning: the command was clipped at the amplifier's "
            f"[{amp.v_min:g}, {amp.v_max:g}] V "
            f"in {', '.join(map(str, res.clipped))} ticks of the iterations 0-{len(res.clipped) - 1}: "
            "the trajectory asks for more than the amplifier gives (a model whose weights are too "
            "small, or a reference beyond the stroke), and learning cannot go past the rail",
            file=sys.stderr,
        )
    return 0

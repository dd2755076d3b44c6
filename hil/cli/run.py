"""``hil run``: feedforward plus feedback over CAN, recorded."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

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

DEMAG_PERIOD = 0.05  # s: one cycle of the demagnetising sine (20 Hz), as ``hil tune`` uses at least
DEFAULT_DURATION = 4.0  # s: a built-in trajectory's, unless --duration (a CSV one runs its own)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    r = sub.add_parser("run", help="run feedforward plus feedback over CAN")
    r.add_argument(
        "--model",
        help="host model file (TOML); default: the packaged default model; a file of axes ([axis.x], "
        "[axis.y], ...) runs every axis in one loop",
    )
    r.add_argument(
        "--trajectory",
        default="triangle",
        help="triangle (default), staircase, step or FILE.csv; for a stage also raster, lissajous, circle "
        "(x and y)",
    )
    r.add_argument(
        "--duration",
        type=V.positive,
        help=f"[s] (default: a CSV trajectory's own, {DEFAULT_DURATION:g} for the built-in ones)",
    )
    r.add_argument("--rate", type=V.rate, help="loop rate [Hz] (default: the model's controller rate)")
    r.add_argument("--no-ff", action="store_true", help="feedback only")
    r.add_argument(
        "--allow-saturation",
        action="store_true",
        help="run a reference that needs more than the model's input range (checked before tick 0; "
        "refused without this)",
    )
    r.add_argument("--allow-worse-model", action="store_true", help=WORSE_HELP)
    r.add_argument(
        "--ff-off",
        type=_parts_arg,
        default=(),
        metavar="PART[,PART]",
        help="for a model with [effects.*] (hil diagnose's augmented model): parts of the augmented "
        "feedforward to switch off (dynamics, delay, asymmetry, creep, amplifier, encoder_error; "
        "all of them but hysteresis: the PI inverse alone)",
    )
    r.add_argument(
        "--record",
        type=V.path,
        default="run.csv",
        help="recording (CSV, with a JSON sidecar; default run.csv)",
    )
    r.add_argument(
        "--log", type=V.path, help="raw CAN log, any python-can format (.blf, .asc, .log, .trc, .csv, .mf4)"
    )
    r.add_argument("--force", action="store_true", help="overwrite an existing recording or log")
    r.add_argument("--sim-model", help="simulated actuator on the virtual bus (default: --model)")
    r.add_argument(
        "--fault",
        help="fault injection on the simulated node, e.g. drop=0.01,corrupt=0.001 "
        "(answers later than about a period after their command are stale)",
    )
    r.add_argument("--realtime", action="store_true", help="real-time clock also on the virtual bus")
    r.add_argument(
        "--stale-ticks",
        type=V.nonnegative_int,
        metavar="N",
        help="stop when no valid encoder frame came for more than N ticks in a row "
        "(default: the ticks in 10 ms, at least 5: 10 at 1 kHz, 20 at 2 kHz; at most those in 1 s)",
    )
    r.add_argument(
        "--demag",
        type=V.nonnegative_int,
        default=0,
        metavar="N",
        help="start with a decaying sine of N cycles of 50 ms (a known hysteresis state; needs v_min < 0); "
        "it is part of the recording, the statistics and the 10^7-tick limit",
    )
    r.add_argument(
        "--plot",
        nargs="?",
        const="",
        metavar="PNG",
        help="draw the recording at the end (default: the recording's name with .png)",
    )
    r.add_argument(
        "--no-status",
        action="store_true",
        help="do not publish LoopStatus frames (the tracking error hil monitor shows; real time only)",
    )
    r.add_argument("--json", action="store_true", help="print the statistics as JSON")
    rt_args(r)
    bus_args(r)
    r.set_defaults(fn=main)


def main(a: argparse.Namespace) -> int:
    from firmware_sim.faults import FaultConfig
    from hil import trajectories
    from hil.errors import (
        AmplifierFault,
        BadInput,
        NodeDisabled,
        Saturated,
        SecondHost,
        SecondNode,
        StaleEncoder,
        StatusLost,
        UnexpectedStop,
        Unstable,
    )
    from hil.experiment import Experiment, run
    from hil.files import check_outputs
    from hil.recording import sidecar_path
    from hil.safety import RAIL_SHARE
    from hil.stats import bus_load_warning

    if a.log:
        from hil.canlog import check_log_path

        check_log_path(a.log)  # before anything is opened
    from hil.stage import is_stage_file

    if is_stage_file(a.model):  # a model file of several axes: one loop for all of them
        from hil.cli import run_stage

        return run_stage.main(a)
    if a.trajectory in ("raster", "lissajous", "circle"):
        raise BadInput(
            f"--trajectory {a.trajectory}: a path of two axes; --model needs a stage's file "
            "([axis.x], [axis.y])"
        )
    model = load_model(a.model)
    if not a.no_ff:
        check_worse_model(model, a.allow_worse_model)
    sim_model = load_model(a.sim_model) if a.sim_model else None
    rate = a.rate if a.rate is not None else model.controller.rate
    if a.demag < 0:
        raise ValueError(f"--demag must be 0 or more cycles, got {a.demag}")
    if a.demag and model.amplifier.v_min >= 0:
        raise ValueError("--demag needs a bipolar amplifier (the model's v_min < 0)")
    bus = bus_config(a)
    from hil.clocks import check_rt_priority

    check_rt_priority(a.rt_priority)  # None: nothing asked
    faults = FaultConfig.parse(a.fault) if a.fault else None
    traj_file = a.trajectory if a.trajectory not in trajectories.BUILT_IN else None
    check_outputs(
        {
            "--record": a.record,
            "the recording's sidecar": sidecar_path(a.record),
            "--log": a.log,
            "--plot": _plot_path(a),
        },
        {"--model": a.model, "--sim-model": a.sim_model, "--trajectory": traj_file},
        force=a.force,
    )
    if traj_file is not None:
        from hil.files import check_text

        check_text(traj_file, "--trajectory", "CSV trajectory text file")
    given = a.duration if a.duration is not None else None if traj_file else DEFAULT_DURATION
    traj = trajectories.by_name(a.trajectory, model, DEFAULT_DURATION if given is None else given)
    plain = traj.duration if given is None else given  # a CSV trajectory's own, unless --duration
    V.check_run(
        rate,
        plain,
        realtime=a.realtime or not bus.is_virtual,
        bitrate=bus.nominal_bitrate,
        rate_from="--rate" if a.rate is not None else f"{model.source}: [controller] rate",
        duration_from="--duration" if given is not None else f"--trajectory {traj_file}: its duration",
    )
    V.check_demag(a.demag, DEMAG_PERIOD, rate, plain)  # the prefix is sampled: before it is built
    duration = plain
    prefix = 0.0  # [s] of --demag's sine before the trajectory: recorded, not in the error figures
    if a.demag:
        bare = traj.duration
        traj = trajectories.demagnetised(traj, a.demag, DEMAG_PERIOD, 1.0 / rate)
        prefix = traj.duration - bare
        duration = plain + prefix
    if a.ff_off and (a.no_ff or not model.effects):  # switched off what would not run anyway
        why = "--no-ff runs no feedforward" if a.no_ff else f"{model.source} has no [effects.*]"
        raise BadInput(f"--ff-off {','.join(a.ff_off)}: {why}, so there is nothing to switch off")
    ff = None
    if not a.no_ff and model.effects:  # an effect without a stable inverse: refused before the bus
        from hil.experiment import make_feedforward

        ff = make_feedforward(model, dt=1.0 / rate)
        if a.ff_off:  # a part the model has not got: switched off, it would say it did something
            has = ff.describe()["ran"]
            missing = [p for p in a.ff_off if p not in has]
            if missing:
                raise BadInput(
                    f"--ff-off {','.join(missing)}: {model.source}'s feedforward has no such part "
                    f"(its parts: {', '.join(has)})"
                )
            ff = make_feedforward(model, dt=1.0 / rate, parts=_ff_parts(a.ff_off))
    if not a.allow_saturation:
        from hil.safety import feedforward_problem, reach_problem

        sampled = traj.sample(1.0 / rate, duration)
        problem = reach_problem(model, sampled, 1.0 / rate)
        if problem is not None:  # known before tick 0: nothing is driven
            raise BadInput(
                f"{_reach_cause(a, model, sampled, rate, prefix, traj_file or traj.name)}: {problem}; "
                "--allow-saturation runs it anyway"
            )
        problem = feedforward_problem(ff, sampled, 1.0 / rate)
        if problem is not None:
            raise BadInput(
                f"--model {a.model}: {problem} on --trajectory {traj_file or traj.name}; "
                "--allow-saturation runs it anyway"
            )
    exp = Experiment(
        model,
        traj,
        rate=rate,
        duration=duration,
        stale_ticks=a.stale_ticks,
        use_feedforward=not a.no_ff,
        ff_parts=_ff_parts(a.ff_off),
        rail_share=None if a.allow_saturation else RAIL_SHARE,
        bus=bus,
        sim_model=sim_model,
        record=a.record,
        log=a.log,
        faults=faults,
        realtime=True if a.realtime else None,
        publish_status=False if a.no_status else None,
        rt_priority=a.rt_priority,
        score_from=prefix,
        meta={"command": " ".join(sys.argv), "demag_cycles": a.demag, "demag_prefix_s": prefix},
    )
    announce("run", bus)
    warn("run", expected_load_warning(rate, bus, status=exp.publishes_status()))
    res = run(exp, raise_errors=False)
    stats = res.stats.as_dict()
    plot = None
    plot_path = _plot_path(a)
    if plot_path is not None and res.record is not None and res.stats.ticks >= 2:
        from hil.formats import load_recording
        from hil.plots import plot_recordings

        plot = str(plot_recordings({Path(res.record).name: load_recording(res.record)}, plot_path))
    if a.json:
        print(
            json.dumps({**stats, "record": str(res.record) if res.record else None, "plot": plot}, indent=2)
        )
    elif not stats["ticks"]:  # stopped at start-up: no figures to give (the reason follows)
        print("0 ticks: the loop did not start" + (f"; recording {res.record}" if res.record else ""))
    else:
        print(
            f"{stats['ticks']} ticks at {stats['rate_hz']:.1f} Hz, missed {stats['missed_pct']:.2f} %, "
            f"max |e| {stats['max_abs_error_m'] * 1e9:.2f} nm, rms {stats['rms_error_m'] * 1e9:.2f} nm"
            # stale ticks measure nothing: their error is unknown, not small
            + (" over the fresh ticks" if stats["stale_ticks"] else "")
            + (f" after the --demag prefix ({prefix:g} s)" if prefix else "")
            + _wrong(stats)
            + (f"; recording {res.record}" if res.record else "")
            + (f"; plot {plot}" if plot else "")
        )
    if res.stats.ticks >= 100:  # a figure worth a warning: what the run counted, beside the estimate
        warn("run", bus_load_warning(res.stats.frames_per_s, bus.nominal_bitrate, "measured bus load"))
    node_stop = isinstance(res.error, AmplifierFault | NodeDisabled | StatusLost | SecondHost | SecondNode)
    if (stats["ff_saturated"] or stats["clipped"]) and not (
        isinstance(res.error, Unstable | Saturated) or node_stop
    ):
        lim = f"[{model.amplifier.v_min}, {model.amplifier.v_max}] V"
        print(
            f"hil run: warning: the trajectory is beyond the amplifier's {lim}: feedforward saturated "
            f"in {stats['ff_saturated']} ticks, command clipped in {stats['clipped']}"
            if a.allow_saturation
            else f"hil run: warning: the command was clipped at the amplifier's {lim} in "
            f"{stats['clipped']} ticks, the feedforward saturated in {stats['ff_saturated']}",
            file=sys.stderr,
        )
    if res.error is not None:
        hint = ""
        if isinstance(res.error, StaleEncoder) and exp.is_realtime() and not stats.get("rt_priority"):
            hint = (
                "; this run had no real-time priority: on a busy machine --rt-priority N "
                "(SCHED_FIFO, needs CAP_SYS_NICE) keeps the loop on time"
            )
        print(f"hil run: stopped: {stop_line(res.error)}{hint}", file=sys.stderr)
        if os.environ.get("HIL_DEBUG") and isinstance(res.error, UnexpectedStop):
            import traceback  # the stop's cause, as HIL_DEBUG=1 shows for any error

            traceback.print_exception(res.error.__cause__ or res.error, file=sys.stderr)
        return 1
    return 0


def stop_line(error: BaseException) -> str:
    """The stop as the one-line error says it: its name (``AmplifierFault``, ``SecondNode``,
    ``NodeTooSlow``, ...) then its message, as ``--json``'s ``stop_reason`` has it."""
    return f"{type(error).__name__}: {error}"


def _parts_arg(text: str) -> tuple[str, ...]:
    from hil.compensation.feedforward import parts_arg

    return parts_arg(text)


def _reach_cause(a, model, sampled, rate: float, prefix: float, name: str) -> str:
    """The option a reach refusal names: ``--demag`` when its decaying sine is what the trajectory
    after it does not need (the reference from the end of the prefix on is reachable)."""
    from hil.safety import reach_problem

    if a.demag and reach_problem(model, sampled[int(round(prefix * rate)) :], 1.0 / rate) is None:
        return f"--demag {a.demag:g} (its {1 / DEMAG_PERIOD:g} Hz decaying sine before the trajectory)"
    return f"--trajectory {name}"


def _ff_parts(off: tuple[str, ...]) -> tuple[str, ...] | None:
    """The augmented feedforward's parts left on by ``--ff-off`` (None: all)."""
    from hil.compensation import PARTS

    return tuple(p for p in PARTS if p not in off) if off else None


def _wrong(stats: dict) -> str:
    """What went wrong, counted, for the one-line summary: stale ticks and rejected frames."""
    parts = []
    if stats["stale_ticks"]:
        pct = 100.0 * stats["stale_ticks"] / max(1, stats["ticks"])
        parts.append(f"{stats['stale_ticks']} stale ticks ({pct:.2f} %)")
    if stats["rejected_total"]:
        by = ", ".join(f"{k} {v}" for k, v in sorted(stats["rejected"].items()))
        parts.append(f"{stats['rejected_total']} frames rejected ({by})")
    return "; " + ", ".join(parts) if parts else ""


def _plot_path(a: argparse.Namespace) -> Path | None:
    """Where ``--plot`` draws: its value, else the recording's name with ``.png``."""
    if a.plot is None:
        return None
    return Path(a.plot) if a.plot else Path(a.record).with_suffix(".png")

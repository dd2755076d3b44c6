"""``hil tune spring|hysteresis``: the paper's Procedures 1 and 2 in closed loop."""

from __future__ import annotations

import json
import sys

from hil import validate as V
from hil.cli.common import announce, bus_args, bus_config, expected_load_warning, rt_args, warn
from hil.model import load_model


def add_parser(sub) -> None:
    t = sub.add_parser("tune", help="tune the feedforward in closed-loop experiments (Procedures 1, 2)")
    t.add_argument("what", choices=["spring", "hysteresis"])
    t.add_argument(
        "--mode",
        choices=["manual", "auto"],
        default="manual",
        help="manual: the paper's fixed steps; auto: secant search on the asymptotic error",
    )
    t.add_argument("--model", help="host model file: controller, amplifier, encoder and the start guess")
    t.add_argument("--sim-model", help="the simulated actuator on the virtual bus (default: default model)")
    t.add_argument(
        "--n",
        type=V.operators,
        help=f"number of play operators, 1 to {V.MAX_OPERATORS} (thresholds equidistant over [0, v_max))",
    )
    t.add_argument(
        "--thresholds", type=V.nonnegative_list, help="comma-separated thresholds [V] (first must be 0)"
    )
    t.add_argument(
        "--start", type=V.positive_list, help="comma-separated start weights [m/V] (default: 3x the model's)"
    )
    t.add_argument(
        "--step",
        type=V.positive,
        help="manual step: fraction of the start weight (hysteresis) or V/m (spring)",
    )
    t.add_argument("--amplitude", type=V.positive, help="spring: step amplitude [m]")
    t.add_argument(
        "--hold", type=V.positive, help="length of each constant section [s] (default: settling time)"
    )
    t.add_argument("--rate", type=V.rate, help="loop rate [Hz]")
    t.add_argument("--grow-to", type=V.positive_int, help="step 6: double N up to this many operators ...")
    t.add_argument(
        "--target-rms", type=V.positive, help="... while the asymptotic errors' RMS exceeds this [m]"
    )
    t.add_argument(
        "--demag",
        type=V.nonnegative_int,
        help="cycles of a decaying sine before each experiment (default: 10 on a rig, 0 simulated)",
    )
    t.add_argument(
        "--out",
        type=V.path,
        default="tuning",
        help="folder for recordings, tuned model and plot (created; its parent must exist; an existing "
        "one only when empty)",
    )
    t.add_argument(
        "--force", action="store_true", help="write into an existing --out folder that is not empty"
    )
    t.add_argument(
        "--log",
        nargs="?",
        const=".blf",
        help="also write each experiment's CAN traffic, in this python-can format (default .blf)",
    )
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument("--json", action="store_true")
    rt_args(t)
    bus_args(t)
    t.set_defaults(fn=main)


ONLY_FOR = {  # options that one procedure takes and the other would silently ignore
    "spring": ("amplitude",),
    "hysteresis": ("n", "thresholds", "start", "grow_to", "target_rms"),
}


def check_options(a) -> None:
    """Refuse an option that would do nothing: one of the other procedure's, or one of the pair
    ``--grow-to`` / ``--target-rms`` without the other (step 6 needs both)."""
    for what, names in ONLY_FOR.items():
        given = [n for n in names if getattr(a, n, None) is not None]
        if what != a.what and given:
            opt = "--" + given[0].replace("_", "-")
            raise V.BadInput(f"{opt} is an option of hil tune {what}, not of hil tune {a.what}")
    if a.what == "hysteresis" and (a.grow_to is None) != (a.target_rms is None):
        have, miss = ("--grow-to", "--target-rms") if a.target_rms is None else ("--target-rms", "--grow-to")
        raise V.BadInput(
            f"{have} needs {miss}: step 6 doubles the operators up to --grow-to while the asymptotic "
            "errors' RMS exceeds --target-rms; give both or neither"
        )


def main(a) -> int:

    from hil.files import check_outputs
    from hil.tuning import Runner
    from hil.tuning_runner import DEMAG_PERIOD

    V.check_operators(a.thresholds)
    check_options(a)
    from hil.stage import is_stage_file

    if is_stage_file(a.model):  # every axis of a stage in the same experiments
        return _tune_stage(a)
    model = load_model(a.model)
    sim_model = load_model(a.sim_model) if a.sim_model else None
    if a.log:
        from hil.canlog import check_log_path

        a.log = a.log if a.log.startswith(".") else f".{a.log}"
        check_log_path(f"experiment{a.log}")
    bus = bus_config(a)
    rate = a.rate if a.rate is not None else model.controller.rate
    if not bus.is_virtual and rate > V.max_realtime_rate(bus.nominal_bitrate):
        raise V.BadInput(f"--rate {rate:g} Hz is more than the bus carries on the real-time clock")
    if a.demag:  # each experiment's prefix: cycles of at least 50 ms (longer when a level is held longer)
        V.check_demag(a.demag, DEMAG_PERIOD, rate)
    if a.what == "hysteresis" and a.step is not None and a.step >= 1:
        raise V.BadInput(f"--step is a fraction of the start weight: must be < 1, got {a.step:g}")
    check_outputs(
        {"--out": a.out}, {"--model": a.model, "--sim-model": a.sim_model}, folders=("--out",), force=a.force
    )
    from hil.clocks import check_rt_priority

    check_rt_priority(a.rt_priority)  # None: nothing asked
    announce("tune", bus)
    warn("tune", expected_load_warning(rate, bus, status=not bus.is_virtual))  # lock-step sends none
    runner = Runner(
        model,
        a.out,
        bus=bus,
        sim_model=sim_model,
        rate=a.rate,
        log=a.log,
        progress=not a.no_progress,
        kind=a.what,
        demag_cycles=a.demag,
        rt_priority=a.rt_priority,
    )
    import warnings

    caught: list[warnings.WarningMessage] = []
    try:
        with warnings.catch_warnings(record=True) as caught:  # said below in one line each
            warnings.simplefilter("always")
            res, out = _tune(a, runner)
    finally:
        runner.close()
    said = [str(w.message) for w in caught]
    unconverged = [m for m in said if "did not grow again" in m]
    out["converged"] = not unconverged
    out.update({"mode": res.mode, "model_file": res.model_file, "plot": res.plot, "out": str(a.out)})
    if res.dropped_effects:
        out["dropped_effects"] = res.dropped_effects
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        print(", ".join(f"{k}: {v}" for k, v in out.items()))
    for m in said:
        print(f"hil tune: warning: {m}", file=sys.stderr)
    if res.dropped_effects:
        print(
            f"note: the tuned model has no [effects.*]: {', '.join(res.dropped_effects)} of {a.model} "
            "were fitted with the old weights, and the tuning's PI inverse alone took up what they "
            "described; diagnose a run of the tuned model to add them again",
            file=sys.stderr,
        )
    if unconverged:  # a search that never passed its best value found no value: not a tuned model
        print(
            f"hil tune: stopped: the search did not converge ({len(unconverged)} of its searches): "
            f"{res.model_file or 'the result'} holds the best value seen, not a tuned one; do not run "
            "it as tuned "
            "(start closer with --start, or take larger steps with --step)",
            file=sys.stderr,
        )
        return 1
    return 0


def _tune(a, runner) -> tuple:
    """The tuning ``a.what`` on ``runner``: its result and the figures it prints."""
    from hil.tuning import tune_hysteresis, tune_spring

    if a.what == "spring":
        res = tune_spring(runner, step=a.step, amplitude=a.amplitude, mode=a.mode, hold=a.hold)
        out: dict[str, object] = {"c": res.c, "experiments": res.experiments}
    else:
        res = tune_hysteresis(runner, **_procedure2(a), grow_to=a.grow_to, target_rms=a.target_rms)
        out = {"weights": res.weights, "thresholds": res.thresholds, "experiments": res.experiments}
    return res, out


def _tune_stage(a) -> int:
    """``hil tune hysteresis --model STAGE.toml``: Procedure 2 on every axis in the same experiments."""
    from hil.errors import BadInput
    from hil.files import check_outputs
    from hil.stage import load_stage
    from hil.stage_tuning import tune_stage

    if a.what != "hysteresis":
        raise BadInput(f"hil tune {a.what}: a stage's axes are tuned by Procedure 2 (hil tune hysteresis)")
    from hil.cli.common import refuse_unused

    bus_opts = {"interface", "channel", "bitrate", "bus_context", "bus_option", "fd", "data_bitrate"}
    procedure2 = {"thresholds", "n", "start", "mode", "step", "hold"}
    refuse_unused(
        a,
        {"what", "model", "out", "force", "json", "no_progress", *bus_opts, *procedure2},
        f"not available for a stage of several axes ({a.model}; it runs at its axes' [controller] rate)",
    )
    stage = load_stage(a.model)
    check_outputs({"--out": a.out}, {"--model": a.model}, folders=("--out",), force=a.force)
    bus = bus_config(a)
    announce("tune", bus)
    found = tune_stage(stage, a.out, bus=bus, **_procedure2(a))
    out = {
        "axes": {
            ax: {"weights": r.weights, "thresholds": r.thresholds, "experiments": r.experiments}
            for ax, r in found.results.items()
        },
        "stage_experiments": found.experiments,
        "model_file": found.stage_file,
        "out": str(a.out),
    }
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        per = "; ".join(
            f"{ax}: weights {', '.join(f'{w:.4g}' for w in r.weights or [])}"
            for ax, r in found.results.items()
        )
        print(
            f"{found.experiments} stage experiments for {len(found.results)} axes: {per}; {found.stage_file}"
        )
    return 0


def _procedure2(a) -> dict:
    """Procedure 2's options as the command line gives them (one axis and a stage alike)."""
    return {
        "thresholds": a.thresholds,
        "n_operators": a.n,
        "start": a.start,
        "mode": a.mode,
        "step_fraction": a.step if a.step is not None else 0.01,
        "hold": a.hold,
    }

"""The ``hil`` command: ``demo``, ``run``, ``sim``, ``tune``, ``identify``, ``convert``, ``diagnose``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hil.bus import BusConfig, BusError
from hil.loop import LoopError
from hil.model import ModelFileError, load_model
from hil.protocol import ProtocolError
from hil.recording import RecordingError
from hil.tuning import TuningError

BAD_INPUT = (ModelFileError, RecordingError, ProtocolError, ValueError, FileNotFoundError)


def _bus_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "CAN bus (default: your python-can configuration, else the in-process virtual bus)"
    )
    g.add_argument("--interface", help="python-can interface, e.g. socketcan, virtual, pcan")
    g.add_argument("--channel", help="channel, e.g. can0 or vcan0")
    g.add_argument("--bitrate", type=int, help="bit rate [bit/s]")


def _bus(a) -> BusConfig:
    return BusConfig(a.interface, a.channel, a.bitrate)


def cmd_run(a) -> int:
    from firmware_sim.faults import FaultConfig
    from hil import trajectories
    from hil.experiment import Experiment, run

    model = load_model(a.model)
    sim_model = load_model(a.sim_model) if a.sim_model else None
    rate = a.rate or model.controller.rate
    traj = trajectories.by_name(a.trajectory, model, a.duration)
    exp = Experiment(
        model,
        traj,
        rate=rate,
        duration=a.duration,
        use_feedforward=not a.no_ff,
        bus=_bus(a),
        sim_model=sim_model,
        record=a.record,
        log=a.log,
        faults=FaultConfig.parse(a.fault) if a.fault else None,
        realtime=True if a.realtime else None,
        meta={"command": " ".join(sys.argv)},
    )
    res = run(exp, raise_errors=False)
    stats = res.stats.as_dict()
    if a.json:
        print(json.dumps({**stats, "record": str(res.record) if res.record else None}, indent=2))
    else:
        print(
            f"{stats['ticks']} ticks at {stats['rate_hz']:.1f} Hz, missed {stats['missed_pct']:.2f} %, "
            f"max |e| {stats['max_abs_error_m'] * 1e9:.2f} nm, rms {stats['rms_error_m'] * 1e9:.2f} nm"
            + (f"; recording {res.record}" if res.record else "")
        )
    if stats["ff_saturated"] or stats["clipped"]:
        print(
            f"hil run: warning: the trajectory is beyond the amplifier's [{model.amplifier.v_min}, "
            f"{model.amplifier.v_max}] V: feedforward saturated in {stats['ff_saturated']} ticks, "
            f"command clipped in {stats['clipped']}",
            file=sys.stderr,
        )
    if res.error is not None:
        print(f"hil run: stopped: {res.error}", file=sys.stderr)
        return 1
    return 0


def cmd_sim(a) -> int:
    import threading

    from firmware_sim.faults import FaultConfig
    from firmware_sim.node import PiezoNode
    from hil.bus import open_bus

    model = load_model(a.model)
    cfg = _bus(a)
    bus = open_bus(cfg)
    node = PiezoNode(model, bus, 1.0 / a.rate, faults=FaultConfig.parse(a.fault) if a.fault else None)
    print(f"piezo node simulator on {cfg.describe()} at {a.rate:g} Hz (Ctrl-C stops)", file=sys.stderr)
    try:
        node.run_realtime(threading.Event(), duration=a.duration)
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    return 0


def cmd_demo(a) -> int:
    from hil.demo import demo

    demo(Path(a.out), seconds=a.seconds)
    return 0


def _floats(text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        return [float(x) for x in text.replace(" ", "").split(",") if x]
    except ValueError:
        raise ValueError(f"expected comma-separated numbers, got {text!r}") from None


def _read(path, fmt: str | None):
    """A recording (CSV or CAN log), or one of the real data sets (by ``--format`` or its name)."""
    from hil.datasets import load_dataset
    from hil.recording import load_recording

    if fmt or str(path).endswith(".dat") or "smarthysteresis" in Path(path).name.lower():
        return load_dataset(path, fmt)
    return load_recording(path)


def _trim(rec, a):
    """The ``--t-start``/``--t-end`` window of a recording."""
    return rec.window(a.t_start, a.t_end)


def _window_args(p) -> None:
    p.add_argument("--t-start", type=float, help="use the recording from this time [s]")
    p.add_argument("--t-end", type=float, help="use the recording up to this time [s]")


def cmd_tune(a) -> int:
    from hil.tuning import Runner, tune_hysteresis, tune_spring

    model = load_model(a.model)
    sim_model = load_model(a.sim_model) if a.sim_model else None
    runner = Runner(
        model,
        a.out,
        bus=_bus(a),
        sim_model=sim_model,
        rate=a.rate,
        log=a.log,
        progress=not a.no_progress,
        kind=a.what,
    )
    try:
        if a.what == "spring":
            step = a.step if a.step is not None else 0.02 / float(sum(model.weights))
            amp = a.amplitude or 0.3 * float(sum(model.weights)) * model.amplifier.v_max
            res = tune_spring(runner, step=step, amplitude=amp, mode=a.mode, hold=a.hold)
            out = {"c": res.c, "experiments": res.experiments}
        else:
            res = tune_hysteresis(
                runner,
                thresholds=_floats(a.thresholds),
                n_operators=a.n,
                start=_floats(a.start),
                mode=a.mode,
                step_fraction=a.step or 0.01,
                hold=a.hold,
                grow_to=a.grow_to,
                target_rms=a.target_rms,
                demag_cycles=a.demag,
            )
            out = {"weights": res.weights, "thresholds": res.thresholds, "experiments": res.experiments}
    finally:
        runner.close()
    out.update({"mode": res.mode, "model_file": res.model_file, "plot": res.plot, "out": str(a.out)})
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        print(", ".join(f"{k}: {v}" for k, v in out.items()))
    return 0


def cmd_identify(a) -> int:
    from hil.identify import identify
    from hil.model import Amplifier

    rec = _trim(_read(a.recording, a.format), a)
    ident = identify(rec.u, rec.y, a.thresholds, train_fraction=a.train_fraction)
    summary = ident.summary()
    if a.out:
        base = load_model(a.model) if a.model else None
        amp = base.amplifier if base else Amplifier(float(min(0.0, rec.u.min())), float(rec.u.max()))
        model = ident.to_model(amp, base, source=str(a.recording))
        summary["model_file"] = str(model.save(a.out))
    if a.json:
        print(json.dumps(summary, indent=2))
    else:
        print(
            f"weights {summary['weights']} m/V at thresholds {summary['thresholds']} V, offset "
            f"{ident.offset:.4g} m; fit rms {ident.fit_rms:.3g} m "
            f"({summary['fit_rms_pct_of_span']:.2f} % of span), held-out rms "
            f"{ident.heldout_rms if ident.heldout_rms is None else f'{ident.heldout_rms:.3g} m'}"
        )
    return 0


def cmd_convert(a) -> int:
    from hil.datasets import load_dataset, write_recording

    rec = _trim(load_dataset(a.input, a.format), a)
    path = write_recording(rec, a.output)
    print(f"{path}: {rec.t.size} samples, columns {', '.join(rec.columns)}")
    return 0


def cmd_diagnose(a) -> int:
    from hil.diagnose import DiagnosisError, diagnose, public, write_model

    model = load_model(a.model)
    rec = _trim(_read(a.recording, a.format), a)
    val = _read(a.validate, a.format) if a.validate else None
    try:
        res = diagnose(rec, model, val, lag=a.lag, warmup=a.warmup)
    except DiagnosisError as exc:
        raise ValueError(str(exc)) from None
    out_model = Path(
        a.model_out
        or (
            Path(a.report) / "augmented_model.toml"
            if a.report
            else Path(a.recording).stem + "_augmented.toml"
        )
    )
    out_model.parent.mkdir(parents=True, exist_ok=True)
    doc = public(res)
    doc["augmented_model"] = str(write_model(res, out_model))
    if a.report:
        from hil.diagnose.report import write_report

        doc["report"] = [str(p) for p in write_report(res, a.report, Path(a.recording).name)]
    text = json.dumps(doc, indent=2, default=float)
    if a.json == "-":
        print(text)
    else:
        if a.json:
            Path(a.json).write_text(text)
        hf = res["how_far"]
        print(
            f"verdict: {res['verdict']} (effects: {', '.join(res['effects']) or 'none'}); held-out rms "
            f"{hf['rms_before']:.3g} m -> {hf['rms_after']:.3g} m (shrink {hf['shrink']:.0%}), noise floor "
            f"{hf['noise_floor']:.3g} m; augmented model {out_model}"
        )
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hil", description="Hysteresis-compensated piezo actuators over CAN")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="the whole story on the simulator, no hardware needed")
    d.add_argument("--out", default="hil-demo-output", help="folder for the plots and recordings")
    d.add_argument("--seconds", type=float, default=4.0, help="length of each real-time run [s]")
    d.set_defaults(fn=cmd_demo)

    r = sub.add_parser("run", help="run feedforward plus feedback over CAN")
    r.add_argument("--model", help="host model file (TOML); default: the packaged default model")
    r.add_argument("--trajectory", default="triangle", help="triangle, staircase, step or FILE.csv")
    r.add_argument("--duration", type=float, default=4.0, help="[s]")
    r.add_argument("--rate", type=float, help="loop rate [Hz] (default: the model's controller rate)")
    r.add_argument("--no-ff", action="store_true", help="feedback only")
    r.add_argument("--record", default="run.csv", help="recording (CSV, with a JSON sidecar)")
    r.add_argument("--log", help="raw CAN log (.blf, .asc or .log)")
    r.add_argument("--sim-model", help="simulated actuator on the virtual bus (default: --model)")
    r.add_argument("--fault", help="fault injection on the simulated node, e.g. drop=0.01,delay=0.002")
    r.add_argument("--realtime", action="store_true", help="real-time clock also on the virtual bus")
    r.add_argument("--json", action="store_true", help="print the statistics as JSON")
    _bus_args(r)
    r.set_defaults(fn=cmd_run)

    s = sub.add_parser("sim", help="run the simulated piezo node on a bus, on its own clock")
    s.add_argument("--model", help="actuator model file (TOML)")
    s.add_argument("--rate", type=float, default=1000.0, help="node tick rate [Hz]")
    s.add_argument("--duration", type=float, help="stop after this many seconds")
    s.add_argument("--fault", help="fault injection, e.g. drop=0.01,silent_at=5")
    _bus_args(s)
    s.set_defaults(fn=cmd_sim)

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
    t.add_argument("--n", type=int, help="number of play operators (thresholds equidistant over [0, v_max))")
    t.add_argument("--thresholds", help="comma-separated thresholds [V] (first must be 0)")
    t.add_argument("--start", help="comma-separated start weights [m/V] (default: 3x the model's)")
    t.add_argument(
        "--step", type=float, help="manual step: fraction of the start weight (hysteresis) or V/m (spring)"
    )
    t.add_argument("--amplitude", type=float, help="spring: step amplitude [m]")
    t.add_argument("--hold", type=float, help="length of each constant section [s] (default: settling time)")
    t.add_argument("--rate", type=float, help="loop rate [Hz]")
    t.add_argument("--grow-to", type=int, help="step 6: double N up to this many operators ...")
    t.add_argument("--target-rms", type=float, help="... while the asymptotic errors' RMS exceeds this [m]")
    t.add_argument(
        "--demag",
        type=int,
        help="cycles of a decaying sine before each experiment (default: 10 on a rig, 0 simulated)",
    )
    t.add_argument("--out", default="tuning", help="folder for recordings, tuned model and plot")
    t.add_argument("--log", action="store_true", help="also write each experiment's CAN traffic (.blf)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument("--json", action="store_true")
    _bus_args(t)
    t.set_defaults(fn=cmd_tune)

    i = sub.add_parser("identify", help="classical PI identification (non-negative least squares)")
    i.add_argument("recording", help="recording CSV, CAN log, or a data set of ../shared/data/real")
    i.add_argument("--thresholds", type=int, default=4, help="number of thresholds N")
    i.add_argument("--format", help="smarthysteresis or dbo, for the real data sets")
    i.add_argument("--train-fraction", type=float, default=0.7, help="the rest is held out")
    i.add_argument("--model", help="model file to take amplifier, encoder and controller from")
    i.add_argument("--out", help="write the identified model file")
    i.add_argument("--json", action="store_true")
    _window_args(i)
    i.set_defaults(fn=cmd_identify)

    c = sub.add_parser("convert", help="convert a real data set into a recording (CSV, SI units)")
    c.add_argument("input")
    c.add_argument("output")
    c.add_argument("--format", help="smarthysteresis or dbo (default: guessed from the name)")
    _window_args(c)
    c.set_defaults(fn=cmd_convert)

    g = sub.add_parser("diagnose", help="where and why a recording differs from the simulator")
    g.add_argument("recording", help="recording CSV, CAN log, or a data set of ../shared/data/real")
    g.add_argument("--model", required=True, help="the nominal model file")
    g.add_argument("--validate", help="a second recording to score on (default: held-out blocks)")
    g.add_argument(
        "--json", nargs="?", const="-", help="write the result as JSON to this file ('-' or no value: stdout)"
    )
    g.add_argument("--report", help="folder for plots and a Markdown summary")
    g.add_argument(
        "--model-out", help="where to write the augmented model (default: RECORDING_augmented.toml)"
    )
    g.add_argument("--format", help="smarthysteresis or dbo, for the real data sets")
    g.add_argument(
        "--warmup",
        type=float,
        default=0.0,
        help="seconds at the start that are simulated but not fitted or scored (unknown initial state)",
    )
    g.add_argument("--lag", type=int, help="samples by which y lags u (default: the sidecar's, else 0)")
    _window_args(g)
    g.set_defaults(fn=cmd_diagnose)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    try:
        return a.fn(a)
    except BAD_INPUT as exc:
        print(f"hil {a.command}: error: {exc}", file=sys.stderr)
        return 2
    except (BusError, LoopError, TuningError) as exc:
        print(f"hil {a.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"hil {a.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

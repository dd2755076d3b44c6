"""Options and helpers shared by the ``hil`` subcommands."""

from __future__ import annotations

import argparse
import sys

from hil import validate as V
from hil.bus import BusConfig, parse_option


def bus_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "CAN bus (options not given come from your python-can configuration unless it names another "
        "interface; with no interface anywhere, the in-process virtual bus)"
    )
    g.add_argument(
        "--interface", type=V.interface, help="python-can interface, e.g. socketcan, virtual, pcan"
    )
    g.add_argument(
        "--channel",
        help="channel, e.g. can0, vcan0 or a udp_multicast group (two rigs on one machine: "
        "give each its own --bus-option port=N; udp_multicast stays on this machine, hop limit 0, "
        "unless --bus-option hop_limit=1 reaches a node on another machine of the network segment)",
    )
    g.add_argument("--bitrate", type=V.bitrate, help="(nominal) bit rate [bit/s]; also the bus load's base")
    g.add_argument(
        "--bus-context",
        help="section of your python-can configuration (default: [default]); refused when no "
        "configuration file (nor a CAN_CONFIG_<NAME> variable) has it",
    )
    g.add_argument("--fd", action="store_true", default=None, help="CAN FD")
    g.add_argument(
        "--data-bitrate", type=V.positive_int, help="CAN FD data-phase bit rate [bit/s] (implies --fd)"
    )
    g.add_argument(
        "--bus-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any other keyword of python-can's can.Bus (repeatable), e.g. app_name=CANalyzer, "
        "sjw_abr=4, or a bit timing as f_clock=80000000 brp=... (numbers, true/false, JSON parsed)",
    )


def rt_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--rt-priority",
        type=V.rt_priority,
        metavar="N",
        help="run the real-time thread SCHED_FIFO at priority N (1-99; needs root or CAP_SYS_NICE): "
        "another process's load then no longer delays its ticks (what a rig should use)",
    )


def bus_config(a) -> BusConfig:
    """The ``BusConfig`` of the bus options."""
    options: dict = {}
    if a.data_bitrate is not None:
        options.update(fd=True, data_bitrate=a.data_bitrate)
    if a.fd:
        options["fd"] = True
    options.update(parse_option(text) for text in a.bus_option)
    return BusConfig(a.interface, a.channel, a.bitrate, options, a.bus_context)


def announce(command: str, cfg: BusConfig, drives: bool = True) -> None:
    """Say on stderr which bus ``command`` talks to, before anything moves; a bus other than the
    in-process simulator is named as such."""
    where = cfg.checked().describe()
    if cfg.is_virtual:
        print(f"hil {command}: bus {where} (in-process, simulated node)", file=sys.stderr)
    elif drives:
        print(
            f"hil {command}: bus {where}: NOT the in-process simulator, this drives the actuator on that bus",
            file=sys.stderr,
        )
    else:
        print(f"hil {command}: bus {where}", file=sys.stderr)


def expected_load_warning(rate: float, cfg: BusConfig, status: bool = True) -> str | None:
    """The bus-load warning for the loop at ``rate`` [Hz] on ``cfg``, before it runs (``status``:
    the loop sends its LoopStatus frames)."""
    from hil.protocol import Codec
    from hil.stats import bus_load_warning, loop_frames_per_s

    fps = loop_frames_per_s(rate, Codec(), status=status)
    return bus_load_warning(fps, cfg.nominal_bitrate, "expected bus load")


def warn(command: str, text: str | None) -> None:
    if text:
        print(f"hil {command}: warning: {text}", file=sys.stderr)


def floats(text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        return [float(x) for x in text.replace(" ", "").split(",") if x]
    except ValueError:
        raise ValueError(f"expected comma-separated numbers, got {text!r}") from None


def invertible_model(path: str | None, option: str = "--model"):
    """The model file ``path`` (``None``: the default), refused as ``hil run`` refuses it when
    Theorem 6 cannot invert it (``check_inverse_model``: Assumption 5, positive branch slopes)."""
    import numpy as np

    from hil.errors import BadInput
    from hil.hysteresis import check_inverse_model
    from hil.model import load_model

    model = load_model(path) if path else load_model()
    try:
        check_inverse_model(np.asarray(model.thresholds, float), np.asarray(model.weights, float))
    except ValueError as exc:
        raise BadInput(f"{option} {path or 'the default model'}: {exc}") from None
    return model


WORSE_HELP = (
    "run a model hil diagnose wrote although its correction did worse than the model it was "
    "diagnosed against on the report data ([diagnosis] report_shrink < 0; refused without this)"
)


def check_worse_model(model, allowed: bool, option: str = "--model") -> None:
    """Refuse, before anything is driven, a model whose diagnosis did worse on its report data than
    the model it was diagnosed against (``hil.model.worse_problem``), unless ``allowed``."""
    from hil.errors import BadInput
    from hil.model import worse_problem

    problem = worse_problem(model)
    if problem is not None and not allowed:
        raise BadInput(f"{option} {problem}; --allow-worse-model runs it anyway")


def read_recording(path, fmt: str | None, model=None):
    """A recording of any format (``hil.formats.choose_format``). A CAN log holds encoder counts:
    without ``model`` the default model's resolution scales them, and a note says so."""
    from hil.formats import choose_format, load_recording
    from hil.model import load_model

    default = model is None and choose_format(path, fmt).needs_model
    rec = load_recording(path, fmt, model=load_model() if default else model)
    for note in rec.notes:  # e.g. a killed run's recording: readable, and said so
        print(f"note: {note}", file=sys.stderr)
    if default:
        print(
            f"note: {path}: encoder counts scaled with the default model's resolution "
            f"{rec.meta['encoder_resolution_m']:.4g} m (give --model for another)",
            file=sys.stderr,
        )
    return rec


def trim(rec, a):
    """The ``--t-start``/``--t-end`` window of a recording."""
    check_window(a)
    return rec.window(a.t_start, a.t_end)


def check_window(a) -> None:
    """``--t-start`` before ``--t-end``: an empty window is a mistake in the options, not the file."""
    if a.t_start is not None and a.t_end is not None and not a.t_start < a.t_end:
        raise V.BadInput(f"--t-start {a.t_start:g} s must be before --t-end {a.t_end:g} s")


def window_args(p) -> None:
    p.add_argument("--t-start", type=V.nonnegative, help="use the recording from this time [s]")
    p.add_argument("--t-end", type=V.positive, help="use the recording up to this time [s]")


def refuse_unused(a, used: set[str] | frozenset[str], why: str) -> None:
    """Refuse (``BadInput``) the first option given on the command line that this path of the
    command does not honour: an option differing from its default whose destination is not in
    ``used`` (``_main`` keeps each option's default and flag on the namespace); ``why`` ends the
    message (e.g. "not for a stage's coupling"). An option silently ignored gives a wrong answer."""
    defaults: dict = getattr(a, "_defaults", {})
    flags: dict = getattr(a, "_flags", {})
    for dest, flag in flags.items():
        if dest in used or dest not in defaults:
            continue
        if getattr(a, dest, None) != defaults[dest]:
            raise V.BadInput(f"{flag}: {why}")


def read_stage_recordings(record, stage) -> dict:
    """One run's recordings of every axis of ``stage`` (``hil.stage_run.load_stage_recordings``),
    with what the reader says of them on stderr (a killed run's, read to the rows every axis has)."""
    from hil.stage_run import load_stage_recordings

    recs = load_stage_recordings(record, stage)
    for rec in recs.values():
        for note in rec.notes:
            print(f"note: {note}", file=sys.stderr)
    return recs

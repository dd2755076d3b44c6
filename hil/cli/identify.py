"""``hil identify``: classical PI identification (NNLS) of a recording."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from hil import validate as V
from hil.cli.common import floats, invertible_model, read_recording, trim, window_args
from hil.errors import BadInput


def add_parser(sub) -> None:
    i = sub.add_parser("identify", help="classical PI identification (non-negative least squares)")
    i.add_argument("recording", help="recording CSV, CAN log, or a data set of ../shared/data/real")
    i.add_argument(
        "--n",
        type=V.operators,
        default=4,
        help=f"number of operators, 1 to {V.MAX_OPERATORS}, thresholds equidistant (default 4)",
    )
    i.add_argument("--thresholds", help="comma-separated thresholds [V], the first 0 (instead of --n)")
    i.add_argument("--format", help="csv, can_log, dbo or smarthysteresis (default: by suffix and content)")
    i.add_argument("--train-fraction", type=float, default=0.7, help="the rest is held out")
    i.add_argument(
        "--model", help="model file to take amplifier, encoder (a CAN log's resolution) and controller from"
    )
    i.add_argument("--v-min", type=float, help="the amplifier's lowest output [V] (overrides --model)")
    i.add_argument("--v-max", type=float, help="the amplifier's highest output [V] (overrides --model)")
    i.add_argument("--out", type=V.path, help="write the identified model file")
    i.add_argument(
        "--stage",
        metavar="STAGE.toml",
        help="identify the coupling of this stage's axes from one run's recordings NAME_AXIS.csv "
        "(give NAME.csv, as hil run --record wrote them); --out writes the stage with it",
    )
    i.add_argument("--force", action="store_true", help="replace an existing --out file")
    i.add_argument("--json", action="store_true")
    i.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    i.add_argument(
        "--lag",
        type=int,
        help="samples by which y lags u (default: the sidecar's y_lag_samples, else 0)",
    )
    window_args(i)
    i.set_defaults(fn=main)


def amplifier_range(a, base, u) -> tuple[float, float]:
    """The amplifier's range for the model file: ``--v-min/--v-max``, else ``--model``'s
    ``[amplifier]``, else the default model's. Never the data's span: a recording rarely drives the
    amplifier to its limits, and a model that carried the span would refuse every other recording."""
    from hil.model import load_model as default

    ref = base.amplifier if base is not None else default().amplifier
    lo = ref.v_min if a.v_min is None else a.v_min
    hi = ref.v_max if a.v_max is None else a.v_max
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise BadInput(f"--v-min/--v-max must be finite with v_min < v_max, got {lo}, {hi}")
    if u.min() < lo - 1e-9 * (hi - lo) or u.max() > hi + 1e-9 * (hi - lo):
        raise BadInput(
            f"{a.recording}: the input spans [{u.min():.4g}, {u.max():.4g}] V, outside the amplifier "
            f"range [{lo:g}, {hi:g}] V: give --v-min/--v-max"
        )
    return float(lo), float(hi)


def main(a) -> int:
    if a.stage:
        return _coupling(a)
    from hil.identify import identify
    from hil.model import Amplifier

    if a.out:
        from hil.files import check_outputs

        out = Path(a.out)
        check_outputs({"--out": out}, {"the recording": a.recording, "--model": a.model}, force=a.force)
    thresholds = floats(a.thresholds)
    if thresholds is not None and not thresholds:
        raise BadInput("--thresholds: give at least one threshold")
    V.check_operators(thresholds)
    base = invertible_model(a.model) if a.model else None  # as hil run refuses it
    rec = trim(read_recording(a.recording, a.format, base), a)
    lo, hi = amplifier_range(a, base, rec.u)
    if thresholds is not None and max(thresholds) >= hi:
        raise BadInput(f"--thresholds: {max(thresholds):g} V is not below the amplifier's v_max {hi:g} V")
    fresh = rec.columns.get("fresh")  # a loop recording: held samples are not measurements
    lag = int(rec.meta.get("y_lag_samples", 0)) if a.lag is None else a.lag  # as hil diagnose
    try:
        ident = identify(
            rec.u,
            rec.y,
            a.n,
            thresholds=thresholds,
            train_fraction=a.train_fraction,
            measured=None if fresh is None else fresh > 0.5,
            lag=lag,
            v_range=(lo, hi),
            progress=False if a.no_progress else None,  # a bar on a terminal
        )
    except BadInput as exc:  # the data's fault, said of the data: name the file
        raise BadInput(str(exc) if str(exc).startswith("--") else f"{a.recording}: {exc}") from None
    if max(ident.thresholds) >= hi:
        raise BadInput(
            f"threshold {max(ident.thresholds):g} V is not below the amplifier's v_max {hi:g} V: "
            "give --thresholds or a wider --v-min/--v-max"
        )
    from hil.hysteresis import check_inverse_model

    try:
        check_inverse_model(np.asarray(ident.thresholds), np.asarray(ident.weights))
    except ValueError as exc:
        raise BadInput(f"the identified model could not be inverted ({exc}); nothing written") from None
    summary = ident.summary()
    summary["amplifier"] = {"v_min": lo, "v_max": hi}
    # a range the data never visited is not granted (hil run refuses beyond it), unless asked for
    seen = (float(rec.u.min()) if a.v_min is None else lo, float(rec.u.max()) if a.v_max is None else hi)
    span = None if seen == (lo, hi) else seen
    summary["identified_span"] = span
    if a.out:
        amp = base.amplifier if base else Amplifier(lo, hi)
        amp.v_min, amp.v_max = lo, hi
        model = ident.to_model(amp, base, source=str(a.recording))
        model.identified_span = span
        import tomllib

        from hil.model import model_from_dict

        model_from_dict(tomllib.loads(model.to_toml()), str(a.out))  # what hil run will load
        try:
            model.save(out)  # atomic
        except OSError as exc:
            raise BadInput(f"--out {a.out}: cannot write ({exc.strerror or exc})") from None
        summary["model_file"] = str(out)
    if a.json:
        print(json.dumps(summary, indent=2))
    else:
        print(
            f"weights {summary['weights']} m/V at thresholds {summary['thresholds']} V, offset "
            f"{ident.offset:.4g} m; fit rms {ident.fit_rms:.3g} m "
            f"({summary['fit_rms_pct_of_span']:.2f} % of span), "
            + (
                f"held-out rms {ident.heldout_rms:.3g} m; "
                if ident.heldout_rms is not None
                else "no held-out part (--train-fraction 1); "
            )
            + f"amplifier [{lo:g}, {hi:g}] V"
            + (f", identified over [{span[0]:.4g}, {span[1]:.4g}] V (hil run keeps to it)" if span else "")
            + (f"; y paired with u {ident.lag_samples} sample(s) before it" if ident.lag_samples else "")
        )
        for note in ident.notes:
            print(f"note: {a.recording}: {note}")
        if ident.start_state is not None:
            print(
                "note: the recording seems to start where an earlier run left the actuator, not in the "
                "virgin state: a play state estimated at its start fitted the training part better, "
                f"and the weights were fitted from it ({', '.join(f'{z:.4g}' for z in ident.start_state)} "
                "V; start_state in --json)"
            )
        for line in overfit_notes(ident):
            print(line)
    return 0


# a held-out RMS this many times the fit's: what was fitted does not hold beyond the training part
OVERFIT = 10.0


def overfit_notes(ident) -> list[str]:
    """The held-out part (which chose nothing) far worse than the fit: say so, with what to do."""
    held, fit = ident.heldout_rms, ident.fit_rms
    if held is None or not held > OVERFIT * max(fit, 1e-15):
        return []
    state = " and the start state estimated from it" if ident.start_state is not None else ""
    return [
        f"note: the held-out rms is {held / max(fit, 1e-15):.0f} times the fit's ({held:.3g} m against "
        f"{fit:.3g} m): the weights{state} fit the training part but do not hold beyond it; a "
        "recording that covers the input's range more than once (two cycles or more) identifies them"
    ]


def _coupling(a) -> int:
    """``--stage``: the coupling matrix of the stage's axes from one run's recordings."""
    from hil.cli.common import read_stage_recordings, refuse_unused
    from hil.coupling import identify_coupling
    from hil.files import check_outputs
    from hil.stage import load_stage
    from hil.stage_run import axis_record_path

    refuse_unused(
        a,
        {"recording", "stage", "out", "force", "json", "no_progress"},
        "not for a stage's coupling (--stage), which is fitted on the whole of one run's recordings",
    )
    stage = load_stage(a.stage)
    if len(stage.axes) < 2:
        raise BadInput(f"--stage {a.stage}: one axis, no coupling to identify")
    paths = {ax: axis_record_path(a.recording, ax) for ax in stage.names}
    recs = read_stage_recordings(a.recording, stage)
    if a.out:
        check_outputs(
            {"--out": Path(a.out)}, {"--stage": a.stage, **{str(p): p for p in paths.values()}}, force=a.force
        )
    c = identify_coupling(stage, recs)
    found = stage.__class__(dict(stage.axes), dict(stage.node_ids), c, stage.source)
    if a.out:
        found.save(a.out)
    if a.json:
        print(json.dumps({"axes": stage.names, "coupling": c.tolist(), "out": a.out}, indent=2))
    else:
        rows = "; ".join(
            f"{ax}: " + ", ".join(f"{stage.names[j]} {c[i, j] * 100:+.2f} %" for j in range(len(c)) if j != i)
            for i, ax in enumerate(stage.names)
        )
        print(
            f"coupling (share of each other axis's voltage): {rows}" + (f"; wrote {a.out}" if a.out else "")
        )
    return 0

"""``hil diagnose``: where and why a recording differs from the simulator."""

from __future__ import annotations

import json
import math
from pathlib import Path

from hil import validate as V
from hil.cli.common import invertible_model, read_recording, trim, window_args
from hil.errors import BadInput


def add_parser(sub) -> None:
    g = sub.add_parser("diagnose", help="where and why a recording differs from the simulator")
    g.add_argument("recording", help="recording CSV, CAN log, or a data set of ../shared/data/real")
    g.add_argument("--model", required=True, help="the nominal model file")
    g.add_argument("--validate", help="a second recording to report on (default: the final block)")
    g.add_argument(
        "--json",
        nargs="?",
        const="-",
        type=V.path_or_stdout,
        help="write the result as JSON to this file ('-' or no value: stdout)",
    )
    g.add_argument(
        "--report",
        type=V.path,
        help="folder for plots, a Markdown summary and the augmented model (created; its parent must exist)",
    )
    g.add_argument(
        "--model-out",
        type=V.path,
        help="where to write the augmented model (default: beside the recording, or into --report)",
    )
    g.add_argument("--force", action="store_true", help="replace an existing augmented model or --json file")
    g.add_argument("--format", help="csv, can_log, dbo or smarthysteresis (default: by suffix and content)")
    g.add_argument(
        "--warmup",
        type=float,
        default=0.0,
        help="seconds at the start of each recording that are simulated but not fitted or scored",
    )
    g.add_argument("--lag", type=int, help="samples by which y lags u (default: the sidecar's, else 0)")
    window_args(g)
    g.set_defaults(fn=main)


def _same_recording(a: str, b: str) -> bool:
    """The same file (path, link); a copy, another format or a window of it is found by its
    samples (``_shared_samples``)."""
    from hil.files import same

    return same(Path(a), Path(b))


def _shared_samples(rec, val) -> bool:
    """Whether ``val`` holds a run of samples of ``rec`` (the same data in another format, or a
    window of it): held-out data that took part in the fit. Judged on the first 64 samples of
    ``val`` (input and output) found in a row in ``rec``, to the 7 digits every format keeps."""
    import numpy as np

    u, y, vu, vy = rec.u, rec.y, val.u, val.y
    m = min(64, vu.size)
    if m == 0 or u.size < m:
        return False

    def close(a, b) -> bool:
        return bool(np.allclose(a, b, rtol=1e-7, atol=1e-7 * (float(np.max(np.abs(b))) or 1.0)))

    for i in np.flatnonzero(np.isclose(y[: y.size - m + 1], vy[0], rtol=1e-7, atol=1e-12))[:1000]:
        if close(y[i : i + m], vy[:m]) and close(u[i : i + m], vu[:m]):
            return True
    return False


def main(a) -> int:
    from hil.stage import is_stage_file

    if is_stage_file(a.model):  # a stage: the coupling first, then each axis on the voltage it sees
        return _diagnose_stage(a)
    from hil.diagnose import diagnose
    from hil.files import check_outputs, claim_folder

    if not math.isfinite(a.warmup) or a.warmup < 0:
        raise BadInput(f"--warmup must be a finite number of seconds >= 0, got {a.warmup}")
    if a.validate and _same_recording(a.recording, a.validate):
        raise BadInput(
            f"--validate {a.validate} is the recording {a.recording}: a held-out recording must be "
            "another recording (or leave --validate out: the final block is held out)"
        )
    model = invertible_model(a.model)  # as hil run refuses it
    whole = read_recording(a.recording, a.format, model)
    rec = trim(whole, a)
    val = read_recording(a.validate, a.format, model) if a.validate else None
    if val is not None and _shared_samples(whole, val):
        raise BadInput(
            f"--validate {a.validate} holds samples of the recording {a.recording} (the same data, or "
            "a window of it): a held-out recording must be another recording (or leave --validate "
            "out: the final block is held out)"
        )
    src = Path(a.recording)
    if a.model_out:
        out_model = Path(a.model_out)
    elif a.report:
        out_model = Path(a.report) / "augmented_model.toml"
    else:
        out_model = src.with_name(src.stem + "_augmented.toml")
    inputs = {"the recording": a.recording, "--model": a.model, "--validate": a.validate}
    json_file = a.json if a.json not in (None, "-") else None
    # the augmented model and the --json file are kept unless --force, never written over an input;
    # the --report folder is created (its parent must exist), the augmented model may go into it
    model_name = "--model-out" if a.model_out else "the augmented model"
    check_outputs(
        {"--report": a.report, model_name: out_model, "--json": json_file},
        inputs,
        force=a.force,
        folders=("--report",),
    )
    res = diagnose(rec, model, val, lag=a.lag, warmup=a.warmup)
    doc = res.to_json()
    try:
        if a.report:
            claim_folder(a.report)  # before the augmented model, which may go into it
        doc["augmented_model"] = str(res.write_model(out_model, force=a.force, inputs=inputs.values()))
        if a.report:
            from hil.diagnose.report import write_report

            doc["report"] = [str(p) for p in write_report(res, a.report, src.name)]
    except OSError as exc:
        raise BadInput(f"cannot write the outputs ({exc.strerror or exc}: {exc.filename})") from None
    text = json.dumps(doc, indent=2, allow_nan=False)
    if a.json == "-":
        print(text)
    else:
        if a.json:
            try:
                Path(a.json).write_text(text)
            except OSError as exc:
                raise BadInput(f"--json {a.json}: cannot write ({exc.strerror or exc})") from None
        hf = res.how_far
        shrink = round(hf["shrink"], 2) + 0.0  # a rounded -0.001 printed as '-0%'
        print(
            f"verdict: {res.verdict} (effects: {', '.join(res.effects) or 'none'}); report rms "
            f"{hf['rms_before']:.3g} m -> {hf['rms_after']:.3g} m (shrink {shrink:.0%}; weights "
            f"refit alone {hf['rms_weights_only']:.3g} m), noise floor {hf['noise_floor']:.3g} m; "
            f"augmented model {out_model}"
        )
        for line in start_state_notes(res.start_state, model.amplifier.v_min < 0):
            print(line)
        for line in alike_notes(res.steps, res.effects):
            print(line)
        for line in carried_effects_notes(model):
            print(line)
        for line in worse_notes(hf, val is not None):
            print(line)
        for line in one_pass_notes(rec.u, res.effects):
            print(line)
        print(transfer_line(res.transfers, hf))
    return 0


def transfer_line(transfers: bool | None, how_far: dict) -> str:
    """Whether the chosen correction holds on the report data (``Diagnosis.transfers``)."""
    if transfers is None:
        return "transfers: - (no correction chosen)"
    tr = how_far["transfer"]
    if transfers:
        return (
            f"transfers: yes (report shrink {tr['report_shrink']:.0%}, select shrink "
            f"{tr['select_shrink']:.0%}, weight refit alone {tr['weights_report_shrink']:.0%})"
        )
    return f"transfers: NO, the correction does not hold on the report data: {'; '.join(tr['reasons'])}"


def worse_notes(how_far: dict, validated: bool) -> list[str]:
    """The augmented model doing worse than the model given on the report data, which took no part
    in any choice: what the fit recording chose does not hold there."""
    before, after = how_far["rms_before"], how_far["rms_after"]
    if not (after > before):
        return []
    where = "the --validate recording" if validated else "the held-out final block"
    return [
        f"note: on {where} the augmented model is worse than the model given ({after:.3g} m against "
        f"{before:.3g} m): what the fit recording chose does not hold there; hil run and hil learn "
        "refuse it unless --allow-worse-model (fit on a recording that passes the input's range more "
        "than once, from a known start state)"
    ]


def one_pass_notes(u, effects: list[str]) -> list[str]:
    """A drift fitted on a recording whose input passes its range once each way
    (``hil.diagnose.where.sweeps``): time and input go together along one pass, so a curve in time
    and the loop cannot be told apart on it."""
    from hil.diagnose.where import sweeps

    up, down = sweeps(u)
    if "drift" not in effects or min(up, down) >= 2:
        return []
    return [
        f"note: the recording's input sweeps its range {up} time(s) up and {down} down: a drift in time "
        "cannot be told from the hysteresis on it (time and input go together along one pass); record "
        "two cycles or more"
    ]


def carried_effects_notes(model) -> list[str]:
    """A model that already carries effects (an augmented model diagnosed again): the nominal and
    every candidate's prediction run them, but the weights of every candidate are solved on the bare
    PI's play outputs, without them, so the candidates' rows are not comparable with the nominal."""
    if not model.effects:
        return []
    names = ", ".join(sorted(model.effects))
    return [
        f"note: the model carries effects ({names}): the nominal runs with them, but every candidate's "
        "weights are solved on the bare PI without them, so the candidates are not comparable with "
        "the nominal; diagnose against the model before it was augmented"
    ]


def alike_notes(steps: list[dict], effects: list[str]) -> list[str]:
    """A note for each accepted effect that others explained as well on select data (within one
    standard error, or within 5 % of the gap above the floor: ``as_well`` in its step), which the
    recording cannot tell apart from it."""
    out = []
    for s in steps:
        names = s["effect"].split("+")
        if s.get("chosen") and s.get("as_well") and set(names) <= set(effects):
            out.append(
                f"note: {s['effect']} was taken, but {', '.join(s['as_well'])} explained the select data as "
                "well (within one standard error or 5 % of the gap): this recording cannot tell them "
                "apart (a recording with faster moves, or the other trajectory as the fit recording, may)"
            )
    return out


def start_state_notes(start_state: dict, bipolar: bool) -> list[str]:
    """What to tell the user about the recordings' start states (``Diagnosis.start_state``): a
    state estimated, or one that explains most of the nominal model's misfit but was not adopted
    (a weight refit beside an effect explained as much: the verdict may carry that refit)."""
    fix = (
        "demagnetise before recording (hil run --demag N) to start from the virgin state"
        if bipolar
        else "a unipolar amplifier cannot demagnetise: the state is estimated each time"
    )
    remanent = [k for k, v in start_state.items() if not v["virgin"]]
    notes = []
    if remanent:
        who = " and ".join({"recording": "the recording"}.get(k, f"the {k} recording") for k in remanent)
        notes.append(
            f"note: {who} start{'s' if len(remanent) == 1 else ''} where an earlier run left the "
            "actuator, not in the virgin state the model assumes: the play state was estimated "
            f"(start_state in the JSON); {fix}"
        )
    rec = start_state.get("recording", {})
    from hil.diagnose.diagnosis import STATE_EXPLAINS

    most = (
        rec.get("beyond_the_first_round") is False
        and rec["select_rms"] < STATE_EXPLAINS * rec["select_rms_virgin"]
    )
    if most:
        notes.append(
            "note: the recording may start where an earlier run left the actuator: a start state "
            f"takes the nominal model's select RMS from {rec['select_rms_virgin']:.3g} m to "
            f"{rec['select_rms']:.3g} m, but was not adopted (a weight refit beside an effect explained "
            f"as much, and the verdict may carry that refit); if the rig was not demagnetised, {fix}"
        )
    return notes


def _diagnose_stage(a) -> int:
    """``hil diagnose --model STAGE.toml NAME.csv``: one run's recordings of every axis."""
    from hil.cli.common import read_stage_recordings, refuse_unused
    from hil.stage import load_stage
    from hil.stage_diagnosis import diagnose_stage
    from hil.stage_run import axis_record_path

    refuse_unused(
        a,
        {"recording", "model", "json", "force", "warmup"},
        f"not available for a stage's diagnosis ({a.model}); diagnose an axis apart",
    )
    stage = load_stage(a.model)
    if len(stage.axes) < 2:
        raise BadInput(f"--model {a.model}: one axis; diagnose its recording with its model file")
    paths = {ax: axis_record_path(a.recording, ax) for ax in stage.names}
    recs = read_stage_recordings(a.recording, stage)
    json_file = a.json if a.json not in (None, "-") else None
    if json_file:
        from hil.files import check_outputs

        check_outputs(
            {"--json": json_file}, {"--model": a.model, **{str(p): p for p in paths.values()}}, force=a.force
        )
    found = diagnose_stage(stage, recs, warmup=a.warmup)
    doc = found.to_json()
    if a.json == "-":
        print(json.dumps(doc, indent=2))
    elif json_file:
        Path(json_file).write_text(json.dumps(doc, indent=2))
    if a.json == "-":  # the JSON alone on stdout, as for one axis
        return 0
    names = stage.names
    for i, ax in enumerate(names):
        shares = ", ".join(
            f"{names[j]} {found.coupling[i, j] * 100:+.2f} %" for j in range(len(names)) if j != i
        )
        rep = found.report[ax]
        d = found.axes[ax]
        caveat = ""
        if d.transfers is False:
            why = "; ".join(d.how_far.get("transfer", {}).get("reasons", [])) or "see --json"
            caveat = f"; transfers: no ({why})"
        print(
            f"axis {ax}: coupling {shares} (the PI's residual on the last 30 %: "
            f"{rep['rms_before_m'] * 1e9:.2f} -> {rep['rms_after_m'] * 1e9:.2f} nm); "
            f"then on the voltage it sees: {d.verdict}"
            + (f" ({', '.join(d.effects)})" if d.effects else "")
            + caveat
        )
    return 0

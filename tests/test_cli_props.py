"""Property-based: whatever a user types and whatever the input files hold, ``hil`` answers with exit
code 0, 1 or 2, never a traceback nor a library's own words (every stderr line is ours), and never
changes an input file. ``hil`` runs in-process (``hil.cli.main``) with tiny durations."""

from __future__ import annotations

import contextlib
import hashlib
import io
import itertools
import json
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.cli import main
from hil.formats import load_recording
from hil.model import DEFAULT_MODEL, load_model
from hil.safety import stroke

TALLY: Counter = Counter()
_channels = itertools.count()

# numbers as a user types them: absurd, edge and ordinary
ODD = [
    "0",
    "-0",
    "-1",
    "-5",
    "nan",
    "inf",
    "-inf",
    "1e9",
    "1e308",
    "1e-300",
    "",
    "abc",
    "1,2",
    "0x10",
    "2.5.1",
]
number_text = st.one_of(
    st.sampled_from(ODD),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**6), 10**6).map(str),
)
bad_number = st.one_of(
    st.sampled_from(["0", "-1", "nan", "inf", "-inf", "", "abc", "1e400", "-0"]),
    st.floats(max_value=0.0).map(repr),
)


def mostly(valid, odd=number_text):
    """Two draws in three from the sensible values, one from anything."""
    return st.one_of(valid, valid, odd)


# a duration is tiny or invalid: a valid long one is a long run (a sane behaviour, not a fast test)
small_duration = mostly(st.floats(1e-3, 0.03).map(repr), bad_number)
rate_text = mostly(st.floats(100.0, 20_000.0).map(repr))
bitrate_text = mostly(st.integers(10_000, 1_000_000).map(str))
FAULTS = [
    "drop",
    "delay",
    "jitter",
    "corrupt",
    "freeze_at",
    "silent_at",
    "amp_fault_at",
    "signal_lost_at",
    "seed",
]
fault_text = st.lists(
    st.tuples(st.sampled_from([*FAULTS, "x"]), mostly(st.floats(0.0, 0.02).map(repr))), min_size=1, max_size=3
).map(lambda kv: ",".join(f"{k}={v}" for k, v in kv))
MODEL_KEYS = {
    "v_max = 250.0": "v_max",
    "v_min = -250.0": "v_min",
    "rate = 1000.0": "rate",
    "beta = 5.0e9": "beta",
    "alpha = 10.0": "alpha",
    "signal_period = 0.5e-6": "signal_period",
    "interpolation = 4096": "interpolation",
}
DEFAULT_TOML = DEFAULT_MODEL.read_text()
assert all(k in DEFAULT_TOML for k in MODEL_KEYS)
toml_value = st.one_of(
    st.sampled_from(["0", "-1", "nan", "inf", "1e9", "1e-30", '"x"', "[1, 2]", "true", "1e6", "-300"]),
    st.floats(-1e12, 1e12).map(repr),
)
model_text = st.one_of(
    st.just(DEFAULT_TOML),
    st.just(DEFAULT_TOML),
    st.dictionaries(st.sampled_from(sorted(MODEL_KEYS)), toml_value, max_size=3).map(
        lambda d: _replace_all(DEFAULT_TOML, {k: f"{MODEL_KEYS[k]} = {v}" for k, v in d.items()})
    ),
    st.text(max_size=200),
    st.just("[hysteresis]\nthresholds = [0.0, 1.0]\nweights = [1e-8]\n"),
)
csv_cell = st.one_of(
    st.sampled_from(["0", "1e-6", "nan", "", "x", "-1", "1e300"]), st.floats(-1, 1).map(repr)
)
csv_text = st.one_of(
    st.tuples(
        st.sampled_from(["t,y_ref", "t,u,y", "t,y", "a,b", "", "t,u,y,y_ref,e,u_ff,u_fb"]),
        st.lists(st.lists(csv_cell, min_size=1, max_size=4), max_size=30),
    ).map(lambda hr: hr[0] + "\n" + "\n".join(",".join(r) for r in hr[1])),
    # well-formed: increasing time, numbers
    st.lists(
        st.tuples(st.floats(1e-4, 0.1), st.floats(-1e-5, 1e-5), st.floats(-2e-5, 2e-5)),
        min_size=2,
        max_size=60,
    ).map(lambda rows: _well_formed(rows)),
)


def _well_formed(rows) -> str:
    t, lines = 0.0, []
    for dt, a, b in rows:
        t += dt
        lines.append(f"{t!r},{a * 1e7!r},{b!r},{a!r}")
    return "t,u,y,y_ref\n" + "\n".join(lines) + "\n"


def _replace_all(text: str, subs: dict) -> str:
    for a, b in subs.items():
        text = text.replace(a, b)
    return text


def _hil(argv: list[str], inputs: list[Path]) -> tuple[int, str]:
    """Run ``hil argv``; check the promises; return (exit code, stderr)."""
    before = {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in inputs if p.exists()}
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    text = err.getvalue()
    TALLY[f"{argv[0]}: exit {code}"] += 1
    assert code in (0, 1, 2), (argv, code, text)
    assert "Traceback" not in text, (argv, text)
    lines = [x for x in text.splitlines() if x.strip() and "VirtualBus was not properly shut down" not in x]
    # ours: "hil ..." lines, the node's, and the notes on what a reader read ("note: FILE: ...")
    assert all(x.startswith(("hil", "piezo node", "note: ")) for x in lines), (argv, text)
    if code == 2:
        assert len([x for x in lines if ": bus " not in x and not x.startswith("note: ")]) == 1, (argv, text)
    for p, digest in before.items():
        assert hashlib.sha256(p.read_bytes()).hexdigest() == digest, (argv, f"{p} was modified")
    return code, text


def _opts(draw, table: dict) -> list[str]:
    """Draw a subset of options with values."""
    names = draw(st.lists(st.sampled_from(sorted(table)), unique=True, max_size=len(table)))
    out = []
    for n in names:
        v = draw(table[n])
        out += [n] if v is None else [n, v]
    return out


PROPS = settings(suppress_health_check=[HealthCheck.too_slow], deadline=None)


@pytest.fixture(scope="module", autouse=True)
def _report():
    yield
    print("\nhil CLI property test, exit codes:", dict(sorted(TALLY.items())), "total", sum(TALLY.values()))


@PROPS
@given(st.data())
def test_run(data):
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        model, traj = d / "m.toml", d / "traj.csv"
        model.write_text(data.draw(model_text))
        traj.write_text(data.draw(csv_text))
        argv = ["run", "--duration", data.draw(small_duration), "--channel", f"props-{next(_channels)}"]
        argv += _opts(
            data.draw,
            {
                "--rate": rate_text,
                "--bitrate": bitrate_text,
                "--fault": fault_text,
                "--model": st.just(str(model)),
                "--sim-model": st.just(str(model)),
                "--trajectory": st.sampled_from([str(traj), "triangle", "step", "staircase", "zigzag"]),
                "--no-ff": st.none(),
                "--force": st.none(),
            },
        )
        out = data.draw(
            mostly(st.just("r.csv"), st.sampled_from(["m.toml", "traj.csv", "m.json", "", "sub/r.csv"]))
        )
        argv += ["--record", str(d / out) if out else str(d)]
        if data.draw(st.booleans()):
            log = data.draw(
                mostly(st.sampled_from(["r.log", "r.asc"]), st.sampled_from(["r.csv", "traj.csv", "r.txt"]))
            )
            argv += ["--log", str(d / log)]
        # the command's inputs are never modified; with --force an existing file that is not one of
        # them may be overwritten (that is what --force says)
        _hil(argv, [p for p in (model, traj) if str(p) in argv or "--force" not in argv])


@PROPS
@given(st.data())
def test_sim(data):
    with tempfile.TemporaryDirectory() as d:
        model = Path(d) / "m.toml"
        model.write_text(data.draw(model_text))
        argv = ["sim", "--duration", data.draw(small_duration), "--channel", f"props-{next(_channels)}"]
        argv += _opts(
            data.draw,
            {
                "--rate": mostly(st.floats(100.0, 3_000.0).map(repr)),
                "--fault": fault_text,
                "--model": st.just(str(model)),
                "--bitrate": bitrate_text,
            },
        )
        _hil(argv, [model])


TUNE_OPTS = ["--n", "--step", "--hold", "--amplitude", "--demag", "--rate", "--grow-to", "--target-rms"]


@PROPS
@given(st.data())
def test_tune_refuses_bad_values_before_running(data):
    # one option surely bad, so no tuning runs (a tuning takes seconds); others anything
    what = data.draw(st.sampled_from(["spring", "hysteresis"]))
    bad = data.draw(st.sampled_from(TUNE_OPTS))
    value = data.draw(
        st.sampled_from(["-1", "nan", "abc", "-3", "1.5", "inf"]) if bad == "--demag" else bad_number
    )
    with tempfile.TemporaryDirectory() as d:
        argv = ["tune", what, "--no-progress", "--out", str(Path(d) / "t"), bad, value]
        argv += _opts(data.draw, {o: number_text for o in TUNE_OPTS if o != bad})
        argv += _opts(data.draw, {"--thresholds": number_text, "--start": number_text})
        code, _ = _hil(argv, [])
        assert code == 2


@PROPS
@given(st.data())
def test_demo_refuses_bad_values(data):
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "file").write_text("x")
        argv = ["demo", "--seconds", data.draw(bad_number)]
        if data.draw(st.booleans()):
            argv += ["--out", str(Path(d) / "file")]
        code, _ = _hil(argv, [Path(d) / "file"])
        assert code == 2


def dataset_text(name: str):
    """Rows as the real data sets hold them: DBO tab-separated, 9 columns; SmartHysteresis ',t,y,u'."""
    rows = st.lists(st.lists(st.floats(-100, 100), min_size=9, max_size=9), min_size=2, max_size=40)
    if name.endswith(".dat"):
        return rows.map(lambda rs: "\n".join("\t".join(repr(x) for x in r) for r in rs) + "\n")
    return rows.map(lambda rs: "\n".join(f",{i * 2e-4!r},{r[1]!r},{r[2]!r}" for i, r in enumerate(rs)) + "\n")


@PROPS
@given(st.data())
def test_convert(data):
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        name = data.draw(st.sampled_from(["x.dat", "smarthysteresis_x.csv", "rec.csv"]))
        src = d / name
        src.write_text(data.draw(mostly(dataset_text(name), csv_text)))
        out = data.draw(mostly(st.just("out.csv"), st.sampled_from([name, "out.json", "", "sub/o.csv"])))
        argv = ["convert", str(src), str(d / out) if out else str(d)]
        argv += _opts(
            data.draw,
            {
                "--format": st.sampled_from(["dbo", "smarthysteresis", "nope"]),
                "--t-start": mostly(st.floats(0, 0.004).map(repr)),
                "--t-end": mostly(st.floats(0.004, 1).map(repr)),
                "--force": st.none(),
            },
        )
        _hil(argv, [src])


@st.composite
def recording_text(draw) -> str:
    """A recording of a sine through a spring, with what real files hold: offsets, constant or
    huge y, gaps in time, NaN."""
    n = draw(st.integers(12, 400))
    t = np.arange(n) * draw(st.sampled_from([1e-3, 2e-4, 1.0]))
    u = draw(st.floats(-250, 250)) * np.sin(2 * np.pi * draw(st.floats(0.1, 50)) * t)
    kind = draw(st.sampled_from(["spring", "constant", "huge", "gap", "nan"]))
    y = {"spring": 4e-8 * u, "constant": np.full(n, 1e-6), "huge": 1e300 * np.sign(u)}.get(kind, 4e-8 * u)
    if kind == "gap":
        t[n // 2 :] += 10.0
    if kind == "nan":
        y[n // 3] = np.nan
    return "t,u,y\n" + "\n".join(f"{a!r},{b!r},{c!r}" for a, b, c in zip(t, u, y, strict=True)) + "\n"


# hil identify and hil diagnose belong to the diagnosis work; the property holds them to the same
# promises (no failure found in 160 examples when this was written, so nothing is marked xfail)
@PROPS
@given(st.data())
def test_identify_and_diagnose(data):
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        rec, model = d / "rec.csv", d / "m.toml"
        rec.write_text(data.draw(mostly(recording_text(), csv_text)))
        model.write_text(DEFAULT_TOML)
        if data.draw(st.booleans()):
            argv = ["identify", str(rec), "--out", str(d / data.draw(st.sampled_from(["o.toml", "rec.csv"])))]
            argv += _opts(data.draw, {"--thresholds": number_text, "--train-fraction": number_text})
        else:
            argv = ["diagnose", str(rec), "--model", str(model), "--model-out", str(d / "aug.toml")]
            argv += _opts(data.draw, {"--warmup": number_text, "--lag": number_text})
        _hil(argv, [rec, model])


# --------------------------------------------------------------------------- trajectories (issue 32)
# a CSV trajectory on its own time (a first t after 0, never shifted) and its own duration, within
# the stroke or beyond it (a CSV in um where m is meant): beyond is refused before tick 0, within runs
_MODEL = load_model()
STROKE = stroke(_MODEL.thresholds, _MODEL.weights, _MODEL.amplifier.v_min, _MODEL.amplifier.v_max)


@settings(PROPS, max_examples=30)
@given(st.data())
def test_run_a_trajectory_with_an_offset_within_or_beyond_the_stroke(data):
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        n = data.draw(st.integers(2, 6))
        offset = data.draw(st.one_of(st.sampled_from([0.0, 0.005, 0.01]), st.floats(0.0, 0.02)))
        steps = data.draw(st.lists(st.floats(1e-3, 6e-3), min_size=n - 1, max_size=n - 1))
        t = offset + np.r_[0.0, np.cumsum(steps)]
        share = data.draw(st.one_of(st.sampled_from([0.5, 0.98, 1.05, 1e6]), st.floats(0.0, 2.0)))
        y = share * STROKE * np.array(data.draw(st.lists(st.floats(-1.0, 1.0), min_size=n, max_size=n)))
        traj, rec = d / "traj.csv", d / "r.csv"
        rows = zip(t.tolist(), y.tolist(), strict=True)
        traj.write_text("t,y_ref\n" + "".join(f"{a!r},{b!r}\n" for a, b in rows))
        argv = [
            "run",
            "--trajectory",
            str(traj),
            "--record",
            str(rec),
            "--channel",
            f"props-{next(_channels)}",
        ]
        code, text = _hil(argv, [traj])
        ticks = round(float(t[-1]) * 1000.0)  # its own duration at 1 kHz: ticks 0 .. ticks - 1
        sampled = np.interp(np.arange(max(ticks, 1)) * 1e-3, t, y)  # what the loop is asked for
        peak = float(np.max(np.abs(sampled)))
        if ticks < 2:
            assert code == 2 and "a run needs at least two" in text, text
        elif peak > STROKE * (1 + 1e-9):  # beyond any voltage from any state: refused, nothing run
            assert code == 2 and "traj.csv" in text and "--allow-saturation" in text, text
            assert not rec.exists()
        elif peak <= 0.99 * STROKE and ticks >= 2:  # reachable from any state of the bipolar model
            assert code == 0, text
            r = load_recording(rec)
            assert r.t.size == ticks  # its own duration
            want = np.interp(r.t, t, y)  # its own time: the first value held until its first t
            assert np.allclose(r["y_ref"], want, rtol=0, atol=1e-6 * STROKE), (t, y)


# ------------------------------------------------ issue 32, the data side: BOM, units, .mat layouts

UNIT_TEXT = st.one_of(
    st.sampled_from(["s", "ms", "us", "V", "mV", "kV", "m", "mm", "um", "\u00b5m", "nm", "", "furlong", "1"]),
    st.text(max_size=6),
)
units_value = st.one_of(
    st.none(),
    st.dictionaries(st.sampled_from(["t", "u", "y", "temp"]), UNIT_TEXT, max_size=4),
    st.dictionaries(st.sampled_from(["t", "u", "y"]), st.integers(-3, 3), min_size=1, max_size=2),
    st.sampled_from(["m", 3, 2.5]),
)


@st.composite
def mat_file(draw, path: Path) -> None:
    """A ``.mat`` as MATLAB or ``hil convert`` writes it: vectors as rows or columns, of equal or
    unequal lengths, with or without ``t``, ``units`` of any shape and type, ``meta`` any text."""
    from scipy.io import savemat

    n = draw(st.integers(2, 300))
    t = np.arange(n) * 1e-3
    u = draw(st.floats(1, 250)) * np.sin(2 * np.pi * draw(st.floats(0.5, 20)) * t)
    doc: dict[str, object] = {"t": t, "u": u, "y": 4e-8 * u}
    if draw(st.booleans()):
        doc["y"] = np.asarray(doc["y"]) * 1e3  # in mm, said or not
    for name in draw(st.lists(st.sampled_from(["t", "u", "y"]), unique=True, max_size=2)):
        kind = draw(st.sampled_from(["drop", "short", "matrix", "text"]))
        if kind == "drop":
            doc.pop(name)
        elif kind == "short":
            doc[name] = np.asarray(doc[name])[: max(1, n // 2)]
        elif kind == "matrix":
            doc[name] = np.column_stack([doc[name], doc[name]])
        else:
            doc[name] = "abc"
    units = draw(units_value)
    if units is not None:
        doc["units"] = units
    if draw(st.booleans()):
        doc["meta"] = draw(st.sampled_from(['{"y_lag_samples": 1}', "hello", "[1]", "", '{"a": 1}']))
    if draw(st.booleans()):
        doc["temp"] = np.linspace(20, 21, n)
    savemat(str(path), doc, oned_as=draw(st.sampled_from(["row", "column"])))


@PROPS
@given(st.data())
def test_identify_and_convert_mat_files_of_any_layout(data):
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        src = d / "rec.mat"
        data.draw(mat_file(src))
        out = data.draw(st.sampled_from(["out.csv", "out.mat"]))
        if data.draw(st.booleans()):
            argv = ["identify", str(src), "--no-progress"]
        else:
            argv = ["convert", str(src), str(d / out)]
        code, text = _hil(argv, [src])
        assert "internal error" not in text, (argv, text)  # units of a wrong type: bad input, exit 2


@PROPS
@given(st.data())
def test_a_bom_and_sidecar_units_are_read_in_every_text_input(data):
    """A UTF-8 BOM before a recording, its sidecar, a trajectory or a model file changes nothing;
    units in a sidecar are read (converted to SI) or refused in one line."""
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        rec, model = d / "rec.csv", d / "m.toml"
        bom = data.draw(st.sampled_from(["\ufeff", ""]))
        rec.write_text(bom + data.draw(mostly(recording_text(), csv_text)), encoding="utf-8")
        units = data.draw(units_value)
        if units is not None or data.draw(st.booleans()):
            side = {"units": units} if units is not None else {}
            rec.with_suffix(".json").write_text(data.draw(st.sampled_from(["\ufeff", ""])) + json.dumps(side))
        model.write_text(data.draw(st.sampled_from(["\ufeff", ""])) + DEFAULT_TOML, encoding="utf-8")
        what = data.draw(st.sampled_from(["identify", "convert", "run"]))
        if what == "identify":
            argv = ["identify", str(rec), "--model", str(model), "--no-progress"]
        elif what == "convert":
            argv = ["convert", str(rec), str(d / "out.csv")]
        else:
            traj = d / "traj.csv"
            traj.write_text(bom + "t,y_ref\n0,0\n0.005,1e-7\n0.01,2e-7\n", encoding="utf-8")
            argv = ["run", "--duration", "0.01", "--model", str(model), "--trajectory", str(traj)]
            argv += [
                "--interface",
                "virtual",
                "--channel",
                f"props-{next(_channels)}",
                "--record",
                str(d / "r.csv"),
            ]
        code, text = _hil(argv, [rec, model])
        assert "internal error" not in text, (argv, text)
        if what == "run":
            assert code == 0, text  # a BOM in the model or the trajectory is no error

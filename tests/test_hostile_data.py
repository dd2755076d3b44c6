"""Issue 32, the data side: no lost column, pairing or time in a conversion, ``.mat`` files as
MATLAB writes them (units read, or refused naming the unit), a BOM accepted, damaged CAN logs said
so, too little training data refused, every error naming its file. Each test is one reproduction
of the issue, the rule behind it checked on more than the one case."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.io import savemat

from hil.cli import main
from hil.errors import RecordingError
from hil.formats import load_recording
from hil.model import DEFAULT_MODEL, load_model

BOM = "\ufeff"


@pytest.fixture(scope="module")
def run_rec(tmp_path_factory) -> Path:
    """A finished 0.6 s recording of ``hil run`` on the in-process simulator (y_lag_samples 1)."""
    p = tmp_path_factory.mktemp("rec") / "run.csv"
    argv = ["run", "--duration", "0.6", "--record", str(p), "--interface", "virtual", "--channel", "i32-data"]
    assert main(argv) == 0
    return p


def _identify(path: Path, capsys, *extra: str) -> dict:
    capsys.readouterr()
    assert main(["identify", str(path), "--json", *extra]) == 0
    return json.loads(capsys.readouterr().out)


def _error(argv: list[str], capsys, code: int = 2) -> str:
    capsys.readouterr()
    assert main(argv) == code
    err = [x for x in capsys.readouterr().err.strip().splitlines() if ": bus " not in x]
    assert len(err) == 1, err
    return err[0]


def _csv(t, u, y) -> str:
    return "t,u,y\n" + "".join(
        f"{float(a)!r},{float(b)!r},{float(c)!r}\n" for a, b, c in zip(t, u, y, strict=True)
    )


def _spring(n: int = 400, top: float = 200.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A sampled triangle 0..``top`` V through the default model (virgin state), 1 kHz."""
    from hil.hysteresis import PrandtlIshlinskii

    m = load_model()
    t = np.arange(n) / 1000.0
    u = top * (1 - np.abs(1 - 2 * ((t * 2.5) % 1.0)))
    return t, u, PrandtlIshlinskii(m.thresholds, m.weights).simulate(u)


# ---------------------------------------------------------------- items 4, 5: hil convert


def test_convert_writes_every_column_it_names(run_rec, tmp_path, capsys):
    rows = list(csv.reader(run_rec.open()))
    src = tmp_path / "extra.csv"
    with src.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow([*rows[0], "temp"])
        w.writerows([*r, f"{21 + 0.001 * i!r}"] for i, r in enumerate(rows[1:]))
    for out in ("out.csv", "out.mat"):
        capsys.readouterr()
        assert main(["convert", str(src), str(tmp_path / out)]) == 0
        said = capsys.readouterr().out.split("columns ", 1)[1].strip().split(", ")
        back = load_recording(tmp_path / out)
        assert said == list(back.columns) and "temp" in said, (out, said, list(back.columns))
        np.testing.assert_array_equal(back["temp"], 21 + 0.001 * np.arange(len(rows) - 1))


def test_convert_keeps_the_pairing_and_the_times(run_rec, tmp_path, capsys):
    orig = load_recording(run_rec)
    assert orig.meta["y_lag_samples"] == 1
    for out in ("rc.csv", "rc.mat"):
        assert main(["convert", str(run_rec), str(tmp_path / out)]) == 0
        back = load_recording(tmp_path / out)
        assert back.meta["y_lag_samples"] == 1, out  # top level: every tool reads it there
        np.testing.assert_array_equal(back.t, orig.t)
        # identify pairs the converted recording as it pairs the original
        assert _identify(tmp_path / out, capsys) == _identify(run_rec, capsys)
    # a window keeps its times and says which it was
    rw = tmp_path / "rw.csv"
    assert main(["convert", str(run_rec), str(rw), "--t-start", "0.2", "--t-end", "0.4"]) == 0
    back = load_recording(rw)
    keep = (orig.t >= 0.2) & (orig.t <= 0.4)
    np.testing.assert_array_equal(back.t, orig.t[keep])
    np.testing.assert_array_equal(back.y, orig.y[keep])
    assert back.meta["y_lag_samples"] == 1 and back.meta["window"] == [0.2, 0.4]
    # and the same figures as the window of the original
    assert (
        _identify(rw, capsys)["weights"]
        == _identify(run_rec, capsys, "--t-start", "0.2", "--t-end", "0.4")["weights"]
    )
    # converting the conversion keeps what the first kept
    assert main(["convert", str(rw), str(tmp_path / "rw2.csv")]) == 0
    again = load_recording(tmp_path / "rw2.csv")
    assert again.meta["y_lag_samples"] == 1 and again.meta["window"] == [0.2, 0.4]
    np.testing.assert_array_equal(again.t, back.t)


# ---------------------------------------------------------------- items 8, 14, 17: .mat files


@pytest.mark.parametrize("oned_as", ["row", "column"])
@pytest.mark.parametrize(
    "units,scale",
    [
        (None, {}),
        ({"t": "s", "u": "V", "y": "m"}, {}),
        ({"y": "mm"}, {"y": 1e-3}),
        ({"t": "ms", "u": "mV", "y": "um"}, {"t": 1e-3, "u": 1e-3, "y": 1e-6}),
        ({"y": "\u00b5m", "u": "kV"}, {"y": 1e-6, "u": 1e3}),
        ({"y": "nm", "t": ""}, {"y": 1e-9}),
    ],
)
def test_mat_vectors_are_read_and_their_units_converted(tmp_path, capsys, oned_as, units, scale):
    t, u, y = _spring()
    doc = {"t": t / scale.get("t", 1), "u": u / scale.get("u", 1), "y": y / scale.get("y", 1)}
    if units is not None:
        doc["units"] = units
    p = tmp_path / "m.mat"
    savemat(str(p), doc, oned_as=oned_as)
    rec = load_recording(p)
    np.testing.assert_allclose(rec.t, t, rtol=1e-12)
    np.testing.assert_allclose(rec.u, u, rtol=1e-12)
    np.testing.assert_allclose(rec.y, y, rtol=1e-12)
    if "weights" not in _REFERENCE:  # the same data as a CSV recording in SI units, fitted once
        ref = tmp_path / "ref.csv"
        ref.write_text(_csv(t, u, y))
        _REFERENCE["weights"] = _identify(ref, capsys)["weights"]
    np.testing.assert_allclose(_identify(p, capsys)["weights"], _REFERENCE["weights"], rtol=1e-6, atol=1e-14)


_REFERENCE: dict[str, list[float]] = {}


@pytest.mark.parametrize(
    "units,words",
    [
        ("m", "'units' must map each column"),  # a string (item 14)
        (3, "'units' must map each column"),  # an integer (item 14)
        ({"y": "V"}, "column 'y' is in 'V', which is not a unit of m"),
        ({"u": "furlong"}, "column 'u' is in 'furlong'"),
        ({"t": "m"}, "column 't' is in 'm', which is not a unit of s"),
        ({"y": 5}, "the unit of column 'y' must be a text"),
    ],
)
def test_mat_units_that_cannot_be_right_are_bad_input_naming_the_file(tmp_path, capsys, units, words):
    t, u, y = _spring()
    p = tmp_path / "col_units.mat"
    savemat(str(p), {"t": t, "u": u, "y": y, "units": units})
    err = _error(["identify", str(p)], capsys)
    assert str(p) in err and words in err, err
    assert "internal error" not in err


@pytest.mark.parametrize(
    "doc,words",
    [
        ({"meta": "hello"}, "'meta' is not JSON text"),  # item 21: once `Expecting value` alone
        ({"meta": "[1, 2]"}, "'meta' is not a JSON object"),
        ({"u": np.arange(7.0)}, "'t' has 400 samples, 'u' 7"),
        ({"t": None}, "no vector 't'"),
    ],
)
def test_mat_files_that_cannot_be_read_say_why_and_name_the_file(tmp_path, capsys, doc, words):
    t, u, y = _spring()
    base = {"t": t, "u": u, "y": y, **doc}
    if base["t"] is None:
        base = {"data": np.column_stack([t, u, y])}
    p = tmp_path / "odd.mat"
    savemat(str(p), base)
    err = _error(["identify", str(p)], capsys)
    assert str(p) in err and words in err, err


def test_csv_sidecar_units_are_read_too(tmp_path):
    t, u, y = _spring()
    p = tmp_path / "mm.csv"
    p.write_text(_csv(t, u, y * 1e3))
    p.with_suffix(".json").write_text(json.dumps({"units": {"y": "mm"}}))
    np.testing.assert_allclose(load_recording(p).y, y, rtol=1e-12)
    p.with_suffix(".json").write_text(json.dumps({"units": {"y": "V"}}))
    with pytest.raises(RecordingError, match=r"mm\.json: column 'y' is in 'V'"):
        load_recording(p)


def test_mdf_channel_units_are_read_too(tmp_path):
    asammdf = pytest.importorskip("asammdf")
    t, u, y = _spring()
    mdf = asammdf.MDF(version="4.10")
    mdf.append([asammdf.Signal(u, t, name="u", unit="V"), asammdf.Signal(y * 1e9, t, name="y", unit="nm")])
    mdf.save(str(tmp_path / "nm.mf4"), overwrite=True)
    mdf.close()
    rec = load_recording(tmp_path / "nm.mf4")
    np.testing.assert_allclose(rec.y, y, rtol=1e-12)
    assert rec.notes and "'y' is in nm" in rec.notes[0]


# ---------------------------------------------------------------- item 16: a UTF-8 BOM


def test_a_bom_is_accepted_in_recordings_trajectories_models_and_sidecars(run_rec, tmp_path, capsys):
    rec = tmp_path / "bom.csv"
    rec.write_text(BOM + run_rec.read_text(), encoding="utf-8")
    rec.with_suffix(".json").write_text(BOM + run_rec.with_suffix(".json").read_text(), encoding="utf-8")
    back, orig = load_recording(rec), load_recording(run_rec)
    assert list(back.columns) == list(orig.columns) and back.meta == orig.meta
    np.testing.assert_array_equal(back.y, orig.y)
    model = tmp_path / "bom.toml"
    model.write_text(BOM + DEFAULT_MODEL.read_text(), encoding="utf-8")
    assert load_model(model).weights == load_model().weights
    traj = tmp_path / "traj.csv"
    traj.write_text(BOM + "t,y_ref\n0,0\n0.005,1e-7\n0.01,2e-7\n", encoding="utf-8")
    from hil.trajectories import from_csv

    assert from_csv(traj).y.tolist() == [0.0, 1e-7, 2e-7]
    data = tmp_path / "x.dat"
    data.write_text(BOM + "".join("\t".join(["1.0"] * 9) + "\n" for _ in range(3)), encoding="utf-8")
    assert load_recording(data).u.tolist() == [1.0, 1.0, 1.0]
    assert _identify(rec, capsys, "--model", str(model)) == _identify(run_rec, capsys, "--model", str(model))


# ---------------------------------------------------------------- item 9: the default grid


def test_a_fresh_simulator_recording_is_fitted_from_the_virgin_state(run_rec, capsys):
    rec = load_recording(run_rec)
    doc = _identify(run_rec, capsys)
    assert doc["start_state"] is None, doc["start_state"]  # once "starts where an earlier run left"
    top = float(np.max(np.abs(rec.u[:-1])))  # y[k] answers u[k-1]: the pairs fitted
    assert doc["thresholds"] == pytest.approx([top * j / 4 for j in range(4)])
    capsys.readouterr()
    assert main(["identify", str(run_rec)]) == 0
    assert "not in the virgin state" not in capsys.readouterr().out


def test_a_fit_that_does_not_hold_beyond_its_training_part_is_said_so(tmp_path, capsys):
    # hostile test 12: the first 1.17 s of a fresh 4 s run (less than a cycle) was said to "start
    # where an earlier run left the actuator", its held-out rms 381 times the fit's, without a word
    rec = tmp_path / "fresh.csv"
    assert main(["run", "--duration", "4", "--record", str(rec), "--channel", "i32-overfit"]) == 0
    capsys.readouterr()
    assert main(["identify", str(rec), "--t-end", "1.169"]) == 0
    out = capsys.readouterr().out
    assert "note: the held-out rms is" in out and "do not hold beyond it" in out, out
    assert main(["identify", str(rec)]) == 0  # the whole run: the fit holds
    assert "do not hold beyond it" not in capsys.readouterr().out


def test_the_loop_grid_is_kept_where_the_loops_fit_better(capsys):
    from hil.identify import default_thresholds, identify, loop_thresholds

    # many loops 0..200 V through a PI whose plays sit in the loops' range: the finer loop grid
    t, u, _ = _spring(4000)
    from hil.hysteresis import PrandtlIshlinskii

    y = PrandtlIshlinskii([0.0, 30.0, 60.0, 90.0], [3e-8, 2e-8, 1e-8, 1e-8]).simulate(u)
    ident = identify(u, y, 4, start_state=False)
    assert ident.thresholds == pytest.approx(loop_thresholds(u, 4))
    assert default_thresholds(u, 4) != pytest.approx(loop_thresholds(u, 4))


# ---------------------------------------------------------------- item 11: too little to fit


@pytest.mark.parametrize("fraction", ["0.001", "0.05", "0.1"])
def test_a_train_fraction_that_leaves_too_little_is_refused(tmp_path, capsys, fraction):
    p = tmp_path / "r.csv"
    p.write_text(_csv(*_spring()))
    err = _error(["identify", str(p), "--train-fraction", fraction], capsys)
    assert f"--train-fraction {fraction} leaves" in err and "need 50 or more" in err, err
    assert main(["identify", str(p), "--train-fraction", "0.2"]) == 0  # 80 samples: enough


# ---------------------------------------------------------------- item 15: long recordings


def test_the_reduced_fit_is_the_fit_on_the_rows():
    """The block-wise QR reduction gives the least squares of the rows themselves (a slice or
    any rows), so a long recording costs its length, not its length times the fits' copies."""
    import importlib

    from scipy.optimize import lsq_linear

    I = importlib.import_module("hil.identify")  # the module (hil.identify is also the function)

    rng = np.random.default_rng(3)
    n = 3 * I._BLOCK + 17
    X = np.abs(rng.normal(size=(n, 4))).cumsum(axis=0) / n
    y = X @ [1.0, 0.5, 0.0, 2.0] + 0.3 + rng.normal(0, 0.01, n)
    rows = np.flatnonzero(rng.random(n) < 0.6)
    for sel in (slice(0, n - 1000), rows, [slice(0, 500), slice(900, n)]):
        at = np.r_[tuple(sel)] if isinstance(sel, list) else sel  # the same rows, for numpy
        A = np.column_stack([X[at], np.ones(X[at].shape[0])])
        R, q, rho2 = I._reduce(X, y, sel)
        s = lsq_linear(A, y[at]).x
        np.testing.assert_allclose(R.T @ R, A.T @ A, rtol=1e-9)
        np.testing.assert_allclose(np.sum((R @ s - q) ** 2) + rho2, np.sum((A @ s - y[at]) ** 2), rtol=1e-9)
        assert I._sse(X, y, sel, s) == pytest.approx(np.sum((A @ s - y[at]) ** 2), rel=1e-12)
        got = I._nnls(X, y, sel, 0.0)
        lb = np.zeros(5)
        lb[-1] = -np.inf
        want = lsq_linear(A, y[at], bounds=(lb, np.inf), method="bvls").x
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-8)  # the same fit, as well as
        assert I._sse(X, y, sel, got) <= I._sse(X, y, sel, want) * (1 + 1e-9)  # the data tell


def test_identify_shows_its_progress_on_stderr(capsys):
    from hil.identify import identify

    t, u, y = _spring(2000)
    identify(np.r_[u[1000:], u[:1000]], np.r_[y[1000:], y[:1000]], 4, progress=True)
    err = capsys.readouterr().err
    assert "hil identify: start state" in err and "fit" in err, err
    identify(u, y, 4, progress=False)
    assert capsys.readouterr().err == ""


def test_a_long_csv_is_read_by_the_fast_path_with_the_same_numbers(tmp_path):
    t, u, y = _spring(5000)
    p = tmp_path / "long.csv"
    p.write_text(_csv(t, u, y))
    rec = load_recording(p)
    np.testing.assert_array_equal(rec.y, y)
    # an odd row still gets the row-by-row reader's words
    p.write_text(_csv(t, u, y).replace(f"{float(y[4000])!r}\n", "x\n", 1))
    with pytest.raises(RecordingError, match=r"long.csv: line \d+: 'x' is not a number"):
        load_recording(p)


# ---------------------------------------------------------------- items 21, 22: messages


def test_identification_errors_name_the_recording(tmp_path, capsys):
    p = tmp_path / "short.csv"
    p.write_text("t,u,y\n" + "".join(f"{i * 1e-3!r},{i!r},{i * 1e-8!r}\n" for i in range(5)))
    err = _error(["identify", str(p)], capsys)
    assert err.startswith(f"hil identify: error: {p}: identification needs"), err
    flat = tmp_path / "flat.csv"
    flat.write_text(_csv(*_spring()[:2], np.full(400, 1e-6)))
    assert str(flat) in _error(["identify", str(flat)], capsys)


def _model_with(tmp_path: Path, weights: str) -> Path:
    text = DEFAULT_MODEL.read_text()
    line = next(x for x in text.splitlines() if x.startswith("weights"))
    p = tmp_path / "m.toml"
    p.write_text(text.replace(line, f"weights = {weights}"))
    return p


def test_a_model_that_cannot_be_inverted_is_named_by_hil_run(tmp_path, capsys):
    m = _model_with(tmp_path, "[0.0, 1.2e-8, 0.8e-8, 0.5e-8]")
    argv = ["run", "--duration", "0.01", "--model", str(m), "--interface", "virtual", "--channel", "i32-w1"]
    argv += ["--record", str(tmp_path / "r.csv")]
    err = _error(argv, capsys)
    assert f"{m}: [hysteresis] the first weight w_1 must be positive" in err, err


@pytest.mark.parametrize("weights", ["[1e3, 1e3, 1e3, 1e3]", "[3e-2, 1.2e-2, 0.8e-2, 0.5e-2]"])
def test_huge_weights_are_named_as_weights_not_as_an_encoder_stroke(tmp_path, weights):
    from hil.errors import ModelFileError

    with pytest.raises(ModelFileError, match=r"\[hysteresis\] the weights .* m/V\) give a stroke of") as e:
        load_model(_model_with(tmp_path, weights))
    assert "[encoder]" not in str(e.value)


def test_a_full_disk_names_the_file_it_could_not_write(run_rec, tmp_path):
    """A write that fails for want of room ("[Errno 27] File too large" under a file-size limit,
    as "[Errno 28] No space left on device" on a full disk) names the output, and a run's
    recording keeps what it wrote, its sidecar saying the write failed."""
    import os
    import resource
    import signal
    import subprocess
    import sys

    def small_files():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))

    env = {**os.environ, "HOME": str(tmp_path)}  # no python-can configuration of the user's
    code = "import sys; from hil.cli import main; sys.exit(main(sys.argv[1:]))"
    out = tmp_path / "conv.csv"
    p = subprocess.run(
        [sys.executable, "-c", code, "convert", str(run_rec), str(out)],
        preexec_fn=small_files,
        capture_output=True,
        text=True,
        env=env,
    )
    assert p.returncode == 2 and f"error: {out}: File too large" in p.stderr, p.stderr
    rec = tmp_path / "big.csv"
    argv = ["run", "--duration", "1", "--record", str(rec), "--interface", "virtual", "--channel", "i32-full"]
    p = subprocess.run(
        [sys.executable, "-c", code, *argv], preexec_fn=small_files, capture_output=True, text=True, env=env
    )
    assert p.returncode == 1 and f"File too large: '{rec}'" in p.stderr, p.stderr
    side = json.loads(rec.with_suffix(".json").read_text())
    assert side["finished"] is False and str(rec) in side["write_error"]
    back = load_recording(rec)
    assert 10 < back.t.size < 1000 and np.all(np.isfinite(back.y))


# ---------------------------------------------------------------- item 10: damaged CAN logs


@pytest.fixture(scope="module")
def can_log(tmp_path_factory) -> Path:
    """A 0.6 s lock-step run's CAN log (.blf)."""
    d = tmp_path_factory.mktemp("log")
    argv = ["run", "--duration", "0.6", "--record", str(d / "r.csv"), "--log", str(d / "r.blf")]
    assert main([*argv, "--interface", "virtual", "--channel", "i32-log"]) == 0
    return d / "r.blf"


def _messages(log: Path) -> list:
    import can

    with can.LogReader(str(log)) as reader:
        return list(reader)


def _write(msgs: list, path: Path) -> Path:
    import can

    with can.Logger(str(path)) as out:
        for m in msgs:
            out.on_message_received(m)
    return path


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
def test_a_truncated_can_log_is_read_with_a_note_saying_so(can_log, tmp_path, suffix):
    whole = _write(_messages(can_log), tmp_path / f"whole{suffix}")
    full = load_recording(whole, model=load_model())
    assert full.notes == [] and "damage" not in full.meta
    data = whole.read_bytes()
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(data[: len(data) * 6 // 10 + 7])
    rec = load_recording(cut, model=load_model())
    assert rec.notes and all(str(cut) in n and "truncated" in n for n in rec.notes), rec.notes
    assert rec.meta["damage"] == rec.notes
    assert 0 < rec.t.size < full.t.size


def test_a_can_log_whose_clock_jumps_back_is_read_in_its_longest_stretch(can_log, tmp_path):
    whole = _write(_messages(can_log), tmp_path / "whole.log")
    lines = whole.read_text().splitlines()
    k = len(lines) // 3
    jumped = []  # a canutils log, "(stamp) channel id#data": the clock reset 10 s back after k
    for i, line in enumerate(lines):
        stamp, rest = line[1:].split(")", 1)
        jumped.append(f"({float(stamp) - (10.0 if i >= k else 0.0):.6f}){rest}")
    log = tmp_path / "jump.log"
    log.write_text("\n".join(jumped) + "\n")
    rec = load_recording(log, model=load_model())
    (note,) = rec.notes
    assert f"{log}: its clock jumps back at entry {k + 1} (from t = " in note, note
    assert f"entries {k + 1} to {len(lines)}" in note and "left out" in note, note
    assert np.all(np.diff(rec.t) > 0) and rec.t[-1] < 0.6  # one stretch, no 10 s gap
    full = load_recording(whole, model=load_model())
    assert 0.5 * full.t.size < rec.t.size < full.t.size


def test_blank_lines_are_noted_and_a_column_named_twice_is_refused(tmp_path):
    # every 100th line blank: 1980 of 2000 rows read, no word; t,u,y,y: the last y used, no word
    rows = [f"{k * 1e-3!r},{float(k % 50)!r},{k * 1e-9!r}" for k in range(300)]
    text = "t,u,y\n" + "".join(r + "\n" + ("\n" if k % 100 == 99 else "") for k, r in enumerate(rows))
    p = tmp_path / "blank.csv"
    p.write_text(text)
    rec = load_recording(p)
    assert rec.t.size == 300
    assert any("3 blank line(s) skipped; 300 rows read" in n for n in rec.notes), rec.notes
    d = tmp_path / "twice.csv"
    d.write_text("t,u,y,y\n" + "".join(r + ",0.0\n" for r in rows))
    with pytest.raises(RecordingError, match="names column y twice"):
        load_recording(d)

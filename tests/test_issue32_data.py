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
from hil.model import DEFAULT_MODEL, load_model
from hil.recording import load_recording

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
    err = capsys.readouterr().err.strip().splitlines()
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
    ref = tmp_path / "ref.csv"
    ref.write_text(_csv(t, u, y))
    got, want = _identify(p, capsys)["weights"], _identify(ref, capsys)["weights"]
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-14)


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

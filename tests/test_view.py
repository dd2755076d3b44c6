"""What a rig shows and keeps: `hil plot` for every input kind, `hil run --plot`, exports that read
back equal, and the run options `--demag` and `--stale-ticks`."""

import json
import re

import numpy as np
import pytest

from hil import trajectories as T
from hil.bus import BusConfig
from hil.cli import main
from hil.experiment import Experiment, run
from hil.export import read_mat
from hil.formats import load_recording
from hil.model import load_model

MODEL = load_model()
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One short closed-loop run: its CSV recording and its CAN log."""
    d = tmp_path_factory.mktemp("rec")
    exp = Experiment(
        MODEL,
        T.by_name("triangle", MODEL, 0.4),
        duration=0.4,
        bus=BusConfig("virtual", "plot-export"),
        record=d / "run.csv",
        log=d / "run.asc",
    )
    run(exp)
    return d / "run.csv", d / "run.asc"


def _is_png(path):
    data = path.read_bytes()
    return data[:8] == PNG and len(data) > 10_000


@pytest.mark.parametrize("kind", [pytest.param(0, id="csv"), pytest.param(1, id="can-log")])
def test_plot_writes_an_image_for_each_input_kind(recorded, tmp_path, kind, capsys):
    out = tmp_path / "one.png"
    assert main(["plot", str(recorded[kind]), "--out", str(out)]) == 0
    assert _is_png(out)
    assert main(["plot", str(recorded[kind]), "--out", str(out)]) == 2  # no overwrite unless told
    assert "--force" in capsys.readouterr().err


def test_plot_overlays_several_recordings_and_a_data_set(recorded, tmp_path, real_data):
    out = tmp_path / "overlay.png"
    dbo = real_data / "dbo_piezo_Model_Vi_Do.dat"
    paths = [str(recorded[0]), str(recorded[1])] + ([str(dbo)] if dbo.exists() else [])
    assert main(["plot", *paths, "--out", str(out), "--t-end", "0.3"]) == 0
    assert _is_png(out)


def test_run_plot_writes_the_figure_at_the_end(tmp_path, capsys):
    rec = tmp_path / "r.csv"
    args = ["run", "--duration", "0.3", "--record", str(rec), "--plot", "--channel", "run-plot"]
    assert main(args + ["--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["plot"] == str(rec.with_suffix(".png")) and _is_png(rec.with_suffix(".png"))


def test_convert_to_mat_reads_back_equal(recorded, tmp_path):
    out = tmp_path / "run.mat"
    assert main(["convert", str(recorded[0]), str(out)]) == 0
    rec = load_recording(recorded[0])
    back = read_mat(out)
    assert list(back.columns) == list(rec.columns)
    for c in rec.columns:
        np.testing.assert_array_equal(back[c], rec[c])
    from scipy.io import loadmat

    raw = loadmat(str(out), squeeze_me=True)
    assert raw["units"]["y"].item() == "m" and raw["units"]["u"].item() == "V"
    assert raw["u"].shape == rec.u.shape
    assert json.loads(str(raw["meta"]))["rate_hz"] == rec.meta["rate_hz"]


def test_convert_to_mdf_reads_back_equal(recorded, tmp_path):
    asammdf = pytest.importorskip("asammdf")
    out = tmp_path / "run.mf4"
    assert main(["convert", str(recorded[0]), str(out)]) == 0
    rec = load_recording(recorded[0])
    with asammdf.MDF(str(out)) as mdf:
        for c in rec.columns:
            if c == "t":
                continue
            sig = mdf.get(c)
            np.testing.assert_array_equal(sig.samples, rec[c])
            np.testing.assert_array_equal(sig.timestamps, rec.t)
            assert sig.unit == {"u": "V", "u_ff": "V", "u_fb": "V", "fresh": "1"}.get(c, "m")
    # and the tools read it back as the recording it is, not as a CAN log, sidecar and all
    back = load_recording(out)
    assert list(back.columns) == list(rec.columns) and back.meta == rec.meta
    for c in rec.columns:
        np.testing.assert_array_equal(back[c], rec[c])


def test_exports_are_read_back_by_suffix_and_a_can_log_mf4_stays_a_can_log(recorded, tmp_path):
    from hil.formats import choose_format

    assert main(["convert", str(recorded[0]), str(tmp_path / "run.mat")]) == 0
    np.testing.assert_array_equal(load_recording(tmp_path / "run.mat").y, load_recording(recorded[0]).y)
    pytest.importorskip("asammdf")
    import can

    log = tmp_path / "frames.mf4"  # a python-can log: its own reader
    with can.Logger(str(log)) as w:
        w(can.Message(arbitration_id=0x102, data=bytes(8), is_extended_id=False, timestamp=1.0))
    assert choose_format(log).name == "can_log"


def test_convert_refuses_unknown_suffix_and_overwrite(recorded, tmp_path, capsys):
    assert main(["convert", str(recorded[0]), str(tmp_path / "x.xlsx")]) == 2
    assert "unknown output format" in capsys.readouterr().err
    assert main(["convert", str(recorded[0]), str(recorded[0])]) == 2
    assert "refusing to overwrite an input" in capsys.readouterr().err


def test_run_demag_prefix_and_stale_ticks(tmp_path, capsys):
    rec = tmp_path / "d.csv"
    args = ["run", "--duration", "0.3", "--record", str(rec), "--json", "--channel", "run-demag"]
    assert main(args + ["--demag", "3"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["ticks"] == 300 + 3 * 50  # three 50 ms cycles first
    r = load_recording(rec)
    assert r.meta["demag_cycles"] == 3
    prefix = r["y_ref"][:150]
    assert prefix.min() < 0 < prefix.max() and abs(prefix[-1]) < 0.1 * prefix.max()
    # a lost frame now and then: tolerated with the default, a stop with --stale-ticks 0
    lossy = ["run", "--duration", "0.5", "--record", str(tmp_path / "s.csv"), "--fault", "drop=0.05"]
    assert main(lossy + ["--channel", "run-stale-a"]) == 0
    assert main(lossy + ["--channel", "run-stale-b", "--stale-ticks", "0", "--force"]) == 1
    assert "no valid encoder frame for 1 ticks" in capsys.readouterr().err
    assert main(args + ["--demag", "-1"]) == 2
    # no limit beyond a second of ticks: with the encoder lost the loop would run open (tester 3)
    capsys.readouterr()
    lost = ["run", "--duration", "2", "--fault", "signal_lost_at=0.5", "--channel", "run-stale-c"]
    refused = tmp_path / "refused.csv"
    assert main([*lost, "--stale-ticks", "1000000000", "--record", str(refused)]) == 2
    err = capsys.readouterr().err
    assert "--stale-ticks must be 0 to 1000" in err and "open loop" in err
    assert not refused.exists()  # refused before anything was written
    assert main([*lost, "--stale-ticks", "1000", "--record", str(tmp_path / "c.csv")]) == 1
    out = capsys.readouterr().out  # 1 s stale at most: stopped; its figures say over what
    assert "over the fresh ticks" in out and "stale ticks" in out, out


def test_the_library_logs_outside_the_hot_path(tmp_path, caplog):
    import logging

    with caplog.at_level(logging.INFO, logger="hil"):
        assert (
            main(["run", "--duration", "0.1", "--record", str(tmp_path / "l.csv"), "--channel", "log"]) == 0
        )
    text = caplog.text
    assert "lock-step clock" in text and "stopped: completed after 100 ticks" in text


def test_run_summary_line_counts_stale_ticks_and_rejections(tmp_path, capsys):
    from hil.cli import main

    args = ["run", "--duration", "0.5", "--channel", "summary-wrong", "--record", str(tmp_path / "s.csv")]
    assert main(args + ["--fault", "drop=0.05,seed=2"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert re.search(r"; \d+ stale ticks \(\d+\.\d\d %\), \d+ frames rejected \(counter \d+", line), line
    assert main(args + ["--force"]) == 0  # a clean run says nothing of the kind
    assert "stale" not in capsys.readouterr().out


def test_plot_error_is_over_the_fresh_samples_as_the_run_statistics(tmp_path, capsys):
    from hil.plots import tracking_error

    rec_path = tmp_path / "d.csv"
    argv = ["run", "--duration", "1", "--fault", "drop=0.2,seed=4", "--record", str(rec_path), "--json"]
    assert main(argv) == 0
    stats = json.loads(capsys.readouterr().out)
    rec = load_recording(rec_path)
    e = tracking_error(rec)
    held = rec["fresh"] == 0
    assert held.sum() == stats["stale_ticks"] > 50 and np.isnan(e[held]).all() and np.isfinite(e[~held]).all()
    ok = e[np.isfinite(e)]
    assert np.sqrt(np.mean(ok**2)) == pytest.approx(stats["rms_error_m"], rel=1e-9)
    assert np.max(np.abs(ok)) == pytest.approx(stats["max_abs_error_m"], rel=1e-9)

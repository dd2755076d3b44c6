"""What an outside tester found trying the CLI as a hostile user: each finding's rule, as a test.

Overwritten logs, a demagnetising prefix beyond the tick limit, outputs in folders that do not
exist, binary files given as text, bus-open failures (one line; exit 2 for a bus that cannot exist),
a fault given twice, an unknown configuration context, truncated recordings, a monitor calling a
stopped loop running, and documented figures that must be the tool's own.
"""

import gc
import json
import re
import socket
from pathlib import Path

import can
import pytest

from firmware_sim.faults import FaultConfig
from hil import errors
from hil import protocol as P
from hil.bus import BusConfig, open_bus
from hil.cli import main
from hil.errors import BadInput, BusError, RecordingError
from hil.formats import load_recording
from hil.model import DEFAULT_MODEL
from hil.monitor import Monitor

DOCS = Path(__file__).resolve().parent.parent / "docs"  # where the documentation states each figure once
PNG = b"\x89PNG\r\n\x1a\n" + bytes(range(256))


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """A finished 1 s recording of ``hil run`` (CSV and sidecar), read-only for the tests."""
    p = tmp_path_factory.mktemp("rec") / "run.csv"
    assert main(["run", "--duration", "1", "--record", str(p)]) == 0
    return p


def _copy(rec: Path, to: Path, text: str | None = None, **meta) -> Path:
    """``rec`` and its sidecar copied to ``to``, the CSV's text and sidecar keys replaced if given."""
    to.write_text(rec.read_text() if text is None else text)
    side = json.loads(rec.with_suffix(".json").read_text())
    side.update(meta)
    to.with_suffix(".json").write_text(json.dumps(side))
    return to


def _err_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err, err
    return err


# --------------------------------------------------------------------------- 1. hil sim --log


def test_sim_log_keeps_an_existing_file_unless_force(tmp_path, capsys):
    log = tmp_path / "old.blf"
    log.write_bytes(b"a 4 s recording")
    assert main(["sim", "--log", str(log), "--duration", "0.05"]) == 2
    err = _err_line(capsys)
    assert "--log" in err and "--force" in err and "bus" not in err  # refused before the bus opened
    assert log.read_bytes() == b"a 4 s recording"
    assert main(["sim", "--log", str(log), "--duration", "0.05", "--force"]) == 0
    assert log.read_bytes() != b"a 4 s recording"


# --------------------------------------------------------------------------- 2. --demag length


def test_demag_beyond_the_tick_limit_is_bad_input(tmp_path, capsys):
    assert main(["run", "--demag", "1e9", "--record", str(tmp_path / "r.csv")]) == 2
    err = _err_line(capsys)
    assert "--demag" in err and "at most 10,000,000" in err
    assert not (tmp_path / "r.csv").exists()
    assert main(["tune", "hysteresis", "--demag", "1000000000", "--out", str(tmp_path / "t")]) == 2
    assert "--demag" in _err_line(capsys) and not (tmp_path / "t").exists()


def test_tuning_demag_prefix_is_checked_with_the_hold(tmp_path):
    """Each tuning experiment's cycles last at least its hold: checked before the prefix is built."""
    from hil import trajectories as T
    from hil.model import load_model
    from hil.tuning_runner import Runner

    runner = Runner(load_model(), tmp_path, progress=False, demag_cycles=20_000)
    traj = T.step(1e-6, 0.1)
    assert runner.with_demag(traj, hold=0.01).duration > 1000  # 20,000 x 50 ms: within the limit
    with pytest.raises(BadInput, match="--demag 20000 cycles of 1000 ms"):
        runner.with_demag(traj, hold=1.0)  # 20,000 s at 1 kHz


# --------------------------------------------------------------------------- 3. missing folders


def _missing_folder_cases(rec: Path, tmp: Path) -> list[list[str]]:
    m, model = tmp / "missing", str(DEFAULT_MODEL)
    return [
        ["run", "--duration", "0.05", "--record", str(m / "o.csv")],
        ["run", "--duration", "0.05", "--record", str(tmp / "o.csv"), "--log", str(m / "o.blf")],
        ["run", "--duration", "0.05", "--record", str(tmp / "o.csv"), "--plot", str(m / "o.png")],
        ["sim", "--duration", "0.05", "--log", str(m / "o.blf")],
        ["identify", str(rec), "--out", str(m / "o.toml")],
        ["convert", str(rec), str(m / "o.csv")],
        ["plot", str(rec), "--out", str(m / "o.png")],
        ["diagnose", str(rec), "--model", model, "--json", str(m / "o.json")],
        ["diagnose", str(rec), "--model", model, "--model-out", str(m / "o.toml")],
        ["diagnose", str(rec), "--model", model, "--report", str(m / "report")],
        ["tune", "hysteresis", "--out", str(m / "tuning")],
        ["demo", "--out", str(m / "demo")],
    ]


@pytest.mark.parametrize("case", range(12))
def test_an_output_in_a_folder_that_does_not_exist_is_refused(recording, tmp_path, capsys, case):
    argv = _missing_folder_cases(recording, tmp_path)[case]
    assert main(argv) == 2
    err = _err_line(capsys)
    assert "does not exist" in err and "missing" in err
    assert not (tmp_path / "missing").exists()


def test_an_output_folder_is_created_but_not_its_parents(recording, tmp_path):
    from hil.files import check_outputs

    check_outputs({"--report": tmp_path / "new", "model": tmp_path / "new" / "m.toml"}, folders=("--report",))
    with pytest.raises(BadInput, match="does not exist"):
        check_outputs({"--out": tmp_path / "a" / "b"}, folders=("--out",))
    out = tmp_path / "report"  # the report folder is made, and the augmented model goes into it
    assert main(["diagnose", str(recording), "--model", str(DEFAULT_MODEL), "--report", str(out)]) == 0
    assert (out / "augmented_model.toml").exists() and (out / "summary.md").exists()


def test_an_output_folder_of_the_users_own_files_is_refused_unless_forced(recording, tmp_path, capsys):
    """A tuning and a diagnosis report write into an existing folder only when it is empty (or
    --force); the demo also into its own marked scratch folder. A folder entered with --force is
    never marked, so the user's edits are not overwritten by the next run without --force."""
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "summary.md").write_text("my notes")
    args = ["diagnose", str(recording), "--model", str(DEFAULT_MODEL), "--report", str(mine)]
    assert main(args) == 2
    err = _err_line(capsys)
    assert "--report" in err and "not empty" in err and "--force" in err
    assert (mine / "summary.md").read_text() == "my notes"  # untouched
    assert main(["demo", "--out", str(mine)]) == 2 and "--out" in _err_line(capsys)
    assert main(["tune", "hysteresis", "--out", str(mine)]) == 2 and "--out" in _err_line(capsys)
    assert (mine / "summary.md").read_text() == "my notes"
    # a report piezo-hil made is marked, but is not rewritten without --force (the user may have
    # edited it), even with --model-out elsewhere; an empty folder is fine
    ours = tmp_path / "report"
    assert main([*args[:-1], str(ours)]) == 0 and (ours / ".piezo-hil").exists()
    (ours / "summary.md").write_text("edited")
    elsewhere = ["--model-out", str(tmp_path / "elsewhere.toml")]
    assert main([*args[:-1], str(ours), *elsewhere]) == 2 and "--report" in _err_line(capsys)
    assert (ours / "summary.md").read_text() == "edited"
    assert main(["tune", "hysteresis", "--out", str(ours)]) == 2 and "--out" in _err_line(capsys)
    assert main([*args[:-1], str(ours), "--force"]) == 0 and (ours / "summary.md").read_text() != "edited"
    (tmp_path / "empty").mkdir()
    assert main([*args[:-1], str(tmp_path / "empty")]) == 0 and (tmp_path / "empty" / ".piezo-hil").exists()
    assert main([*args, "--force"]) == 0 and (mine / "summary.md").read_text() != "my notes"
    assert not (mine / ".piezo-hil").exists()  # one --force does not open it for good
    assert main(args) == 2 and "--report" in _err_line(capsys)


def test_the_demo_rewrites_only_its_own_scratch_folder(tmp_path):
    from hil.files import check_outputs, claim_folder

    demo = claim_folder(tmp_path / "demo")
    (demo / "fig.png").write_bytes(PNG)
    check_outputs({"--out": demo}, folders=("--out",), scratch=("--out",))  # a scratch folder: fine
    with pytest.raises(BadInput, match="not empty"):
        check_outputs({"--out": demo}, folders=("--out",))  # tune --out, diagnose --report


# --------------------------------------------------------------------------- 4. binary files


@pytest.mark.parametrize(
    "argv, kind",
    [
        (["run", "--model", "{png}"], "not a TOML model file"),
        (["run", "--sim-model", "{png}"], "not a TOML model file"),
        (["run", "--trajectory", "{png}"], "--trajectory {png}: not a CSV trajectory text file"),
        (["sim", "--model", "{png}", "--duration", "0.05"], "not a TOML model file"),
        (["diagnose", "{rec}", "--model", "{png}"], "not a TOML model file"),
        (["tune", "hysteresis", "--sim-model", "{png}"], "not a TOML model file"),
    ],
)
def test_a_binary_file_given_as_text_is_named(recording, tmp_path, capsys, argv, kind):
    png = tmp_path / "x.png"
    png.write_bytes(PNG)
    fill = {"png": str(png), "rec": str(recording)}
    argv = [a.format(**fill) for a in argv] + (
        ["--record", str(tmp_path / "o.csv")] if argv[0] == "run" else []
    )
    assert main(argv) == 2
    err = _err_line(capsys)
    assert kind.format(**fill) in err and str(png) in err and "codec" not in err


# --------------------------------------------------------------------------- 5. bus-open failures


@pytest.mark.parametrize(
    "opts, says",
    [
        (["--interface", "udp_multicast", "--channel", ""], "--channel '' is not a multicast group"),
        (["--interface", "udp_multicast", "--channel", "not.an.ip"], "'not.an.ip' is not a multicast"),
        (["--interface", "udp_multicast", "--bus-option", "port=abc"], "port 'abc' must be a whole number"),
        (["--interface", "udp_multicast", "--bus-option", "port=-1"], "port -1 must be a whole number"),
        (["--interface", "socketcan", "--channel", "nosuchcan0"], "'nosuchcan0' is no network interface"),
    ],
)
def test_a_bus_that_cannot_exist_is_one_line_and_bad_input(capsys, caplog, opts, says):
    for command in (["monitor", "--once", "--duration", "0.05"], ["run", "--duration", "0.05"]):
        assert main(command + opts) == 2
        assert says in _err_line(capsys)
    gc.collect()
    assert "not properly shut down" not in caplog.text


def test_a_half_built_bus_is_shut_down_and_the_failure_is_one_line(monkeypatch, capsys, caplog):
    """python-can's bus logs "... was not properly shut down" when a constructor that raised after
    ``BusABC.__init__`` is freed; a name the resolver cannot find is bad input (exit 2)."""
    from can.interfaces.udp_multicast import bus as udp

    def unresolvable(*args, **kwargs):
        raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")

    monkeypatch.setattr(udp, "GeneralPurposeUdpMulticastBus", unresolvable)
    with pytest.raises(errors.BusConfigError, match="Name or service not known") as info:
        open_bus(BusConfig("udp_multicast", "239.74.163.77"))
    assert isinstance(info.value, BusError)  # still a bus error to the API's callers
    del info
    gc.collect()
    argv = [
        "monitor",
        "--once",
        "--duration",
        "0.05",
        "--interface",
        "udp_multicast",
        "--channel",
        "239.74.163.77",
    ]
    assert main(argv) == 2
    assert "Name or service not known" in _err_line(capsys)
    gc.collect()
    assert "not properly shut down" not in caplog.text


def test_an_interface_that_fails_to_open_is_a_run_error(monkeypatch, capsys):
    from can.interfaces import virtual

    def unplugged(self, *args, **kwargs):
        can.util.logging.getLogger("can.interfaces.virtual").warning("driver says: adapter unplugged")
        raise can.CanInitializationError("no such adapter attached")

    monkeypatch.setattr(virtual.VirtualBus, "__init__", unplugged)
    assert main(["monitor", "--once", "--duration", "0.05", "--interface", "virtual"]) == 1
    err = _err_line(capsys)  # python-can's own warning folded into the one line
    assert "no such adapter attached" in err and "(python-can: driver says: adapter unplugged)" in err


# --------------------------------------------------------------------------- 6. --fault, --bus-context


def test_a_fault_given_twice_is_refused(capsys):
    with pytest.raises(BadInput, match="drop given twice"):
        FaultConfig.parse("drop=0.1,drop=0.2")
    assert FaultConfig.parse("drop=0.1,corrupt=0.2").corrupt == 0.2
    assert main(["run", "--fault", "drop=0.1,drop=0.2", "--duration", "0.05"]) == 2
    assert "--fault" in _err_line(capsys)


def test_an_unknown_bus_context_is_refused_naming_the_files(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.delenv("CAN_CONFIG_ci", raising=False)
    monkeypatch.setattr(can.util, "CONFIG_FILES", ["~/can.conf", "~/.canrc"])
    (tmp_path / ".canrc").write_text("[default]\ninterface = virtual\n[rig]\nchannel = r\n")
    with pytest.raises(BadInput, match=r"no section \[nosuch\].*~/can.conf, ~/.canrc.*\[default, rig\]"):
        BusConfig(context="nosuch").resolved()
    assert BusConfig(context="rig").resolved().channel == "r"
    monkeypatch.setenv("CAN_CONFIG_ci", json.dumps({"interface": "virtual", "channel": "c"}))
    assert BusConfig(context="ci").resolved().channel == "c"
    assert main(["monitor", "--once", "--duration", "0.05", "--bus-context", "nosuch"]) == 2
    assert "--bus-context nosuch" in _err_line(capsys)


# --------------------------------------------------------------------------- 7. truncated recordings


def test_a_truncated_recording_is_refused(recording, tmp_path, capsys):
    text = recording.read_text()
    rows = text.count("\n") - 1
    cut = text[: int(0.75 * len(text))].rstrip("\n,")  # mid-number
    p = _copy(recording, tmp_path / "cut.csv", cut)
    with pytest.raises(RecordingError, match=r"last row \(line \d+\) is cut short"):
        load_recording(p)
    short = "\n".join(text.split("\n")[: rows // 2]) + "\n"  # whole rows, fewer than the sidecar says
    with pytest.raises(RecordingError, match=f"says rows: {rows}"):
        load_recording(_copy(recording, tmp_path / "short.csv", short))
    for argv in (["identify", str(p)], ["convert", str(p), str(tmp_path / "o.mat")]):
        assert main(argv) == 2
        assert "cut short" in _err_line(capsys)
    assert load_recording(recording).t.size == rows  # the whole file is fine


def test_a_killed_runs_recording_stays_readable(recording, tmp_path, capsys):
    text = recording.read_text()
    lines = text.split("\n")
    cut = "\n".join(lines[:101]) + "\n" + lines[101][:9]  # 100 rows and part of the next
    p = _copy(recording, tmp_path / "killed.csv", cut, finished=False, rows=None)
    rec = load_recording(p)
    assert rec.t.size == 100 and any("did not finish" in n for n in rec.notes)
    assert main(["convert", str(p), str(tmp_path / "o.csv")]) == 0
    assert "note:" in capsys.readouterr().err


# --------------------------------------------------------------------------- 8. hil monitor


def _loop_status(codec: P.Codec, counter: int, t: float) -> can.Message:
    data = codec.fast_encoder("LoopStatus")(TrackingError=1e-9, Reference=1e-6, Counter=counter)
    return can.Message(
        timestamp=t, arbitration_id=codec.message("LoopStatus").frame_id, data=data, is_extended_id=False
    )


def test_the_loop_is_running_only_while_its_status_frames_keep_coming():
    codec = P.Codec()
    mon = Monitor(codec, window=10.0)  # a long window must not keep a stopped loop running
    period = P.cycle_time(codec.db, "LoopStatus")
    for k in range(50):
        mon.feed(_loop_status(codec, k & 0xF, k * period), wall=100.0 + k * period)
    last = 100.0 + 49 * period
    assert mon.snapshot(now=last + 2 * period)["loop"]["running"] is True
    snap = mon.snapshot(now=last + 3.5 * period)
    assert snap["loop"]["running"] is False and snap["loop"]["tracking_error_m"] is not None


# --------------------------------------------------------------------------- 9. documented figures


def test_readme_bus_rate_limit_is_the_tools():
    from hil.validate import max_realtime_rate

    said = re.findall(r"([\d,]+) Hz at 1 Mbit/s", (DOCS / "rig.md").read_text())
    assert said and {int(s.replace(",", "")) for s in said} == {round(max_realtime_rate(1_000_000))}


@pytest.mark.slow
def test_readme_procedure_2_experiments_are_what_the_demo_prints(tmp_path):
    """The Fig. 8 table's auto count is the demo's "Procedure 2 took N closed-loop experiments"
    (the tuning is lock-step whatever the demo's final runs; their period does not enter it)."""
    from hil.compare import compare

    said = re.findall(r"Procedure 2 \(auto, (\d+) experiments\)", (DOCS / "tuning.md").read_text())
    res = compare(tmp_path, period=0.25, periods=1, realtime=False)
    assert said == [str(res["tuning_experiments"])]


# --------------------------------------------------------------------------- 8. a later tester's findings


def test_no_output_overwrites_an_input_or_its_sidecar_and_diagnose_json_needs_force(
    recording, tmp_path, capsys
):
    """``--json REC.json`` once destroyed the recording's ``y_lag_samples``: a recording's sidecar
    is part of the input for every command, ``--force`` or not; an existing --json file needs it."""
    rec = _copy(recording, tmp_path / "rec.csv")
    head, *rows = recording.read_text().splitlines(keepends=True)
    i_y = head.split(",").index("y")
    moved = [
        ",".join(repr(float(x) + 1e-9) if j == i_y else x for j, x in enumerate(r.split(","))) for r in rows
    ]
    val = _copy(recording, tmp_path / "val.csv", head + "".join(moved))  # another one: y moved by 1 nm
    sides = {p: p.with_suffix(".json").read_text() for p in (rec, val)}
    diag = ["diagnose", str(rec), "--model", str(DEFAULT_MODEL), "--validate", str(val)]
    for argv, says in [
        ([*diag, "--json", str(rec.with_suffix(".json")), "--force"], "the recording's sidecar"),
        ([*diag, "--json", str(val.with_suffix(".json")), "--force"], "--validate's sidecar"),
        ([*diag, "--model-out", str(rec.with_suffix(".json")), "--force"], "the recording's sidecar"),
        (["identify", str(rec), "--out", str(rec.with_suffix(".json")), "--force"], "sidecar"),
        (["plot", str(rec), "--out", str(rec.with_suffix(".json")), "--force"], "sidecar"),
    ]:
        assert main(argv) == 2
        err = _err_line(capsys)
        assert says in err and "overwrite an input" in err, err
    old = tmp_path / "old.json"
    old.write_text("mine")
    assert main([*diag[:4], "--json", str(old)]) == 2
    assert "--json" in (err := _err_line(capsys)) and "--force" in err and old.read_text() == "mine"
    assert {p: p.with_suffix(".json").read_text() for p in (rec, val)} == sides  # untouched


def test_the_held_out_recording_must_be_another_recording(recording, tmp_path, capsys):
    rec = _copy(recording, tmp_path / "rec.csv")
    (tmp_path / "link.csv").symlink_to(rec)
    _copy(recording, tmp_path / "copy.csv")
    for val in (rec, tmp_path / "." / "rec.csv", tmp_path / "link.csv", tmp_path / "copy.csv"):
        assert main(["diagnose", str(rec), "--model", str(DEFAULT_MODEL), "--validate", str(val)]) == 2
        err = _err_line(capsys)
        assert f"--validate {val}" in err and "another recording" in err, err


def test_the_held_out_recording_may_not_hold_the_recordings_samples(recording, tmp_path, capsys):
    """The same data in another format, or a window of it, is not held out either; a recording
    of another run is (it reaches the diagnosis)."""
    rec = _copy(recording, tmp_path / "rec.csv")
    assert main(["convert", str(rec), str(tmp_path / "rec.mf4")]) == 0
    assert main(["convert", str(rec), str(tmp_path / "late.csv"), "--t-start", "0.4"]) == 0
    capsys.readouterr()
    for val in (tmp_path / "rec.mf4", tmp_path / "late.csv"):
        assert main(["diagnose", str(rec), "--model", str(DEFAULT_MODEL), "--validate", str(val)]) == 2
        err = _err_line(capsys)
        assert f"--validate {val} holds samples of the recording" in err, err
    other = tmp_path / "other.csv"
    assert main(["run", "--duration", "1", "--trajectory", "staircase", "--record", str(other)]) == 0
    capsys.readouterr()
    out = tmp_path / "d.json"
    argv = ["diagnose", str(rec), "--model", str(DEFAULT_MODEL), "--validate", str(other), "--json", str(out)]
    assert main([*argv, "--model-out", str(tmp_path / "m.toml")]) == 0
    assert json.loads(out.read_text())["verdict"]


@pytest.mark.parametrize(
    "old, new, says",
    [
        ("thresholds = [0.0,", "thresholds = [0.1,", "r_1 must be 0, got 0.1;"),
        ("weights = [3.0e-8, 1.2e-8,", "weights = [3.0e-8, -4.2e-8,", "w_1 + ... + w_2 = -1.2e-08 is not"),
    ],
)
def test_diagnose_and_identify_refuse_the_models_hil_run_refuses(recording, tmp_path, capsys, old, new, says):
    text = DEFAULT_MODEL.read_text()
    assert old in text
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace(old, new))
    for argv in (
        ["run", "--model", str(bad), "--duration", "0.05", "--record", str(tmp_path / "o.csv")],
        ["diagnose", str(recording), "--model", str(bad), "--model-out", str(tmp_path / "aug.toml")],
        ["identify", str(recording), "--model", str(bad)],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()[-1] if argv[0] == "run" else _err_line(capsys)
        assert says in err and "np." not in err, err
        assert argv[0] == "run" or f"--model {bad}" in err
    assert not (tmp_path / "aug.toml").exists()


def test_the_number_of_operators_is_bounded(recording, capsys):
    """``hil identify --n 100000`` ran unbounded; --n and a --thresholds list stop at 64."""
    from hil.validate import MAX_OPERATORS

    many = ",".join(str(i) for i in range(MAX_OPERATORS + 1))
    for argv, says in [
        (["identify", str(recording), "--n", "100000"], "--n: must be <= 64"),
        (["identify", str(recording), "--thresholds", many], "--thresholds: 65 thresholds; at most 64"),
        (["tune", "hysteresis", "--n", "65"], "--n: must be <= 64"),
        (["tune", "hysteresis", "--thresholds", many], "--thresholds: 65 thresholds; at most 64"),
    ]:
        assert main(argv) == 2
        assert says in _err_line(capsys)


@pytest.mark.parametrize("command", ["identify", "convert", "plot", "diagnose"])
def test_a_window_that_ends_before_it_starts_says_so(recording, tmp_path, capsys, command):
    extra = {"convert": [str(tmp_path / "o.mat")], "diagnose": ["--model", str(DEFAULT_MODEL)]}
    argv = [command, str(recording), *extra.get(command, []), "--t-start", "0.8", "--t-end", "0.2"]
    if command == "plot":
        argv += ["--out", str(tmp_path / "o.png")]
    assert main(argv) == 2
    assert "--t-start 0.8 s must be before --t-end 0.2 s" in _err_line(capsys)


def test_a_bad_data_set_is_named_with_its_line_in_our_words(tmp_path, capsys):
    """numpy's words ("use `usecols`...", "Some errors were detected !") leaked from the readers."""
    row = "\t".join(f"{0.1 * j:.6f}" for j in range(7))
    dbo = tmp_path / "d.dat"
    dbo.write_text("\n".join([row] * 30) + "\n" + row[:12] + "\n")  # cut short mid-row
    bad = tmp_path / "bad.dat"
    bad.write_text(f"{row}\n{row.replace('0.200000', '0.2x')}\n{row}\n")
    sh = tmp_path / "s.csv"
    sh.write_text("".join(f",{k * 2e-4:.6f},{k * 0.01:.4f},{k * 0.02:.4f}\n" for k in range(30)))
    for argv, says in [
        (
            ["identify", str(dbo)],
            f"{dbo}: not a dbo file (line 31, the last, has 2 columns, the first row 7: ",
        ),
        (["identify", str(bad)], f"{bad}: not a dbo file (line 2: '0.2x' is not a number)"),
        (
            ["identify", str(dbo), "--format", "smarthysteresis"],
            "not a smarthysteresis file (line 1 has 1 column;",
        ),
        (
            ["convert", str(sh), str(tmp_path / "o.mat"), "--format", "dbo"],
            "not a dbo file (line 1 has 1 column;",
        ),
    ]:
        assert main(argv) == 2
        err = _err_line(capsys)
        assert says in err and "usecols" not in err and "errors were detected" not in err, err
    assert main(["convert", str(sh), str(tmp_path / "o.csv")]) == 0  # a whole file still reads
    assert load_recording(tmp_path / "o.csv").t.size == 30


@pytest.mark.parametrize(
    "argv",
    [
        ["identify", "{rec}", "--out", ""],
        ["plot", "{rec}", "--out", ""],
        ["convert", "{rec}", ""],
        ["diagnose", "{rec}", "--model", "{model}", "--json", ""],
        ["diagnose", "{rec}", "--model", "{model}", "--model-out", ""],
        ["diagnose", "{rec}", "--model", "{model}", "--report", ""],
        ["run", "--duration", "0.05", "--record", ""],
        ["run", "--duration", "0.05", "--record", "{tmp}/o.csv", "--log", ""],
        ["sim", "--duration", "0.05", "--log", ""],
        ["tune", "spring", "--out", ""],
        ["demo", "--out", ""],
    ],
)
def test_an_empty_output_path_is_refused(recording, tmp_path, capsys, argv):
    """``hil identify r.csv --out ""`` wrote nothing and exited 0."""
    argv = [x.format(rec=recording, model=DEFAULT_MODEL, tmp=tmp_path) for x in argv]
    assert main(argv) == 2
    err = _err_line(capsys)
    assert f"argument {argv[argv.index('') - 1]}: an empty path" in err or "argument output" in err, err


def test_two_diagnose_outputs_on_one_file_are_named_as_outputs(recording, tmp_path, capsys):
    """``--json X --model-out X`` said "refusing to overwrite an input": X is another output."""
    x = tmp_path / "x.toml"
    diag = ["diagnose", str(recording), "--model", str(DEFAULT_MODEL)]
    assert main([*diag, "--json", str(x), "--model-out", str(x)]) == 2
    err = _err_line(capsys)
    assert f"--json {x} is also --model-out: two outputs cannot share a file" in err and "input" not in err
    rep = tmp_path / "rep"
    assert main([*diag, "--report", str(rep), "--json", str(rep / "augmented_model.toml")]) == 2
    assert "is also the augmented model: two outputs" in _err_line(capsys)
    assert not x.exists() and not rep.exists()


def test_a_recording_with_a_bad_row_names_its_line(recording, tmp_path, capsys):
    lines = recording.read_text().splitlines(keepends=True)
    word = lines[:5] + [lines[5].replace(lines[5].split(",")[1], "abc", 1)] + lines[6:]
    ragged = lines[:29] + ["0.03,1,2\n"] + lines[30:]
    binary = tmp_path / "z.dat"
    binary.write_bytes(b"1 2 3 4 5\n\0\0\n")
    for p, says in [
        (_copy(recording, tmp_path / "w.csv", "".join(word)), "line 6: 'abc' is not a number"),
        (_copy(recording, tmp_path / "r.csv", "".join(ragged)), "line 30 has 3 fields, the header 8"),
        (binary, "not a dbo file (binary, or not UTF-8 text)"),
    ]:
        assert main(["identify", str(p)]) == 2
        assert f"{p}: {says}" in _err_line(capsys)

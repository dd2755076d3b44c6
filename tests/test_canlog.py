"""CAN logs in every python-can format, both directions in time order, read back with an explicit
model; and the one registry that picks a recording's format."""

import threading
import time

import can
import numpy as np
import pytest

from hil import trajectories as T
from hil.bus import BusConfig, open_bus
from hil.canlog import LOG_SUFFIXES, REORDER_S, CanLog
from hil.cli import main
from hil.experiment import Experiment, run
from hil.formats import choose_format, load_recording
from hil.model import load_model
from hil.protocol import Codec
from hil.recording import RecordingError

MODEL = load_model()
CODEC = Codec()
CMD = CODEC.message("AmpCommand").frame_id
ENC = CODEC.message("EncoderPosition").frame_id
KEEPS_DIRECTION = {".asc", ".blf", ".log", ".mf4", ".trc"}  # python-can's .csv and .db do not


def _formats():
    for s in LOG_SUFFIXES:
        marks = [pytest.mark.skipif(s == ".mf4" and not _asammdf(), reason="asammdf not installed")]
        yield pytest.param(s, id=s[1:], marks=marks)


def _asammdf() -> bool:
    from can.io import mf4

    return getattr(mf4, "asammdf", None) is not None


def _enc(counts: int, counter: int) -> bytes:
    return CODEC.fast_encoder("EncoderPosition")(PositionCounts=counts, Counter=counter)


def _cmd(volts: float, counter: int) -> bytes:
    return CODEC.fast_encoder("AmpCommand")(VoltageSetpoint=volts, OutputEnable=1, Counter=counter)


def _msg(ts: float, fid: int, data: bytes, rx: bool = True) -> can.Message:
    return can.Message(timestamp=ts, arbitration_id=fid, data=data, is_extended_id=False, is_rx=rx)


@pytest.mark.parametrize("suffix", list(_formats()))
def test_run_log_in_every_format_is_ordered_both_ways_and_reads_back(tmp_path, suffix):
    log = tmp_path / f"traffic{suffix}"
    exp = Experiment(
        MODEL,
        T.by_name("triangle", MODEL, 0.2),
        duration=0.2,
        bus=BusConfig("virtual", f"canlog{suffix}"),
        record=tmp_path / "r.csv",
        log=log,
    )
    run(exp)
    frames = [m for m in can.LogReader(str(log))]
    stamps = np.array([m.timestamp for m in frames])
    assert np.all(np.diff(stamps) >= 0), "log not in time order"
    ids = {m.arbitration_id for m in frames}
    assert {CMD, ENC} <= ids  # both directions
    if suffix in KEEPS_DIRECTION:
        assert all(not m.is_rx for m in frames if m.arbitration_id == CMD)  # sent: marked sent
        assert all(m.is_rx for m in frames if m.arbitration_id != CMD)
    rec, csv = load_recording(log, model=MODEL), load_recording(exp.record)
    assert rec.t.size >= csv.t.size
    assert np.max(np.abs(rec.y)) == pytest.approx(np.max(np.abs(csv.y)), rel=1e-6)
    assert np.allclose(np.sort(np.unique(rec.u)), np.sort(np.unique(np.r_[0.0, csv.u])), atol=1e-9)


def test_reader_sorts_and_keeps_the_last_of_frames_sharing_a_time_stamp(tmp_path):
    p = tmp_path / "same.csv"  # python-can's CSV log keeps the stamps as given (.log, .blf do not)
    writer = can.Logger(str(p))
    t0 = 1.7e9
    for m in [  # as a coarse logger can give them: two samples at one stamp, one frame out of order
        _msg(t0 + 0.002, ENC, _enc(30, 2)),
        _msg(t0, CMD, _cmd(1.5, 0), rx=False),
        _msg(t0 + 0.001, ENC, _enc(10, 0)),
        _msg(t0 + 0.001, ENC, _enc(20, 1)),
        _msg(t0 + 0.003, ENC, bytes(8)),  # CRC fails: skipped
    ]:
        writer.on_message_received(m)
    writer.stop()
    rec = load_recording(p, model=MODEL)
    res = MODEL.encoder.resolution
    assert np.allclose(rec.t, [0.0, 0.001], atol=1e-6)
    assert np.allclose(rec.y, [20 * res, 30 * res]) and np.allclose(rec.u, 1.5)
    assert rec.meta["rejected_frames"] == 1


def test_reader_takes_the_resolution_from_the_model_given(tmp_path):
    p = tmp_path / "r.log"
    writer = can.Logger(str(p))
    for k in range(3):
        writer.on_message_received(_msg(1.0 + k * 1e-3, ENC, _enc(100 * k, k)))
    writer.stop()
    with pytest.raises(RecordingError, match="--model"):
        load_recording(p)
    coarse = load_model()
    coarse.encoder.interpolation //= 2  # twice the metres per count
    assert np.allclose(load_recording(p, model=coarse).y, 2 * load_recording(p, model=MODEL).y)


def test_writer_orders_late_frames_and_counts_the_too_late(tmp_path):
    p = tmp_path / "order.asc"
    log = CanLog(p)
    t0 = 1.7e9
    for dt in (0.0, 0.003, 0.001, 0.002, 0.2, 0.0005, 0.3):  # 0.0005 comes after 0.2: too late
        log(_msg(t0 + dt, ENC, _enc(0, 0)), sent=False)
    log.close()
    got = np.array([m.timestamp for m in can.LogReader(str(p))])
    got -= got[0]  # .asc stamps are relative to the first frame
    # in order but for the one frame more than REORDER_S late, written as it came
    assert np.allclose(got, [0.0, 0.001, 0.002, 0.003, 0.0005, 0.2, 0.3], atol=1e-6)
    assert log.late == 1
    assert 0.2 - 0.003 > REORDER_S  # (the test's premise)


def test_unknown_log_suffix_is_refused_with_the_formats():
    with pytest.raises(RecordingError, match=r"\.blf"):
        CanLog("x.txt")  # python-can writes .txt but cannot read it back


@pytest.mark.parametrize(
    "argv",
    [
        pytest.param(["run", "--duration", "0.1", "--log", "x.txt"], id="run"),
        pytest.param(["tune", "spring", "--log", ".txt", "--no-progress"], id="tune"),
    ],
)
def test_cli_refuses_a_log_format_before_opening_the_bus(tmp_path, monkeypatch, capsys, argv):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ".txt" in err[0] and ".blf" in err[0]


def test_sim_log_has_the_nodes_side_both_ways(tmp_path, capsys):
    p = tmp_path / "node.blf"
    channel = "sim-log"

    def command():
        time.sleep(0.15)
        bus = open_bus(BusConfig("virtual", channel))
        try:
            bus.send(_msg(time.time(), CMD, _cmd(0.0, 0), rx=False))
        finally:
            bus.shutdown()

    t = threading.Thread(target=command)
    t.start()
    assert main(["sim", "--duration", "0.4", "--channel", channel, "--log", str(p)]) == 0
    t.join()
    frames = list(can.LogReader(str(p)))
    received = [m for m in frames if m.is_rx]
    assert [m.arbitration_id for m in received] == [CMD]
    assert {ENC} <= {m.arbitration_id for m in frames if not m.is_rx}
    assert "bus virtual:sim-log" in capsys.readouterr().err


def test_identify_reads_a_log_and_says_where_its_resolution_came_from(tmp_path, capsys):
    log = tmp_path / "r.trc"
    argv = ["run", "--duration", "1.0", "--record", str(tmp_path / "r.csv"), "--log", str(log)]
    assert main([*argv, "--channel", "ident-log"]) == 0
    capsys.readouterr()
    assert main(["identify", str(log), "--json"]) == 0
    assert "default model's resolution" in capsys.readouterr().err
    assert main(["identify", str(log), "--model", str(MODEL.source), "--json"]) == 0
    assert "resolution" not in capsys.readouterr().err


@pytest.mark.parametrize(
    "name, first_line, fmt",
    [
        ("run.csv", "t,u,y,y_ref", "csv"),
        ("traffic.csv", "timestamp,arbitration_id,extended,remote,error,dlc,data", "can_log"),
        ("smarthysteresis_piezo.csv", ",0,-1.6,0", "smarthysteresis"),
        ("other_rig.csv", ",0,-1.6,0", "smarthysteresis"),
        ("dbo_piezo.dat", "1.8\t0\t0", "dbo"),
        ("run.blf", "", "can_log"),
        ("run.log.gz", "", "can_log"),
    ],
)
def test_one_registry_chooses_the_format(tmp_path, name, first_line, fmt):
    p = tmp_path / name
    p.write_text(first_line + "\n")
    assert choose_format(p).name == fmt


def test_unknown_format_is_named():
    with pytest.raises(RecordingError, match=r"\.xyz.*--format"):
        choose_format("run.xyz")
    with pytest.raises(RecordingError, match="--format 'excel'"):
        choose_format("run.csv", "excel")


def test_real_data_sets_through_the_registry(real_data):
    dbo = load_recording(real_data / "dbo_piezo_Model_Vi_Do.dat")
    smart = load_recording(real_data / "smarthysteresis_piezo_v150_1hz.csv")
    assert dbo.meta["source_format"] == "dbo" and smart.meta["source_format"] == "smarthysteresis"
    assert np.ptp(dbo.y) > 1e-6 and np.ptp(smart.y) > 1e-6  # metres, not micrometres


def test_can_log_is_closed_when_the_recording_cannot_be_opened(tmp_path):
    """The set-up fails after the CAN log is open (the recording is a folder): the log is closed,
    a valid file, not left open."""
    import can

    from hil import trajectories as T
    from hil.bus import BusConfig
    from hil.experiment import Experiment, run
    from hil.model import load_model

    m = load_model()
    log = tmp_path / "setup.blf"
    exp = Experiment(m, T.step(1e-6, 0.1), bus=BusConfig("virtual", "log-setup"), record=tmp_path, log=log)
    with pytest.raises(OSError):
        run(exp)
    assert list(can.LogReader(str(log))) == []  # a complete, empty BLF file


def test_run_log_holds_the_loop_status_frames_and_the_answers_to_the_last_commands(tmp_path):
    log = tmp_path / "rt.blf"
    exp = Experiment(
        MODEL,
        T.by_name("triangle", MODEL, 0.3),
        duration=0.3,
        realtime=True,  # LoopStatus is published in real time
        bus=BusConfig("virtual", "canlog-rt"),
        log=log,
    )
    res = run(exp)
    frames = list(can.LogReader(str(log)))
    status = CODEC.message("LoopStatus").frame_id
    sent_status = [m for m in frames if m.arbitration_id == status]
    assert len(sent_status) >= 25 and all(not m.is_rx for m in sent_status)  # 10 ms over 0.3 s
    n_cmd = sum(m.arbitration_id == CMD for m in frames)
    n_enc = sum(m.arbitration_id == ENC for m in frames)
    assert res.stats.stop_reason == "completed" and n_cmd == n_enc  # the 0 V stops' answers too


@pytest.mark.parametrize(
    ("suffix", "realtime"),
    [pytest.param(p.values[0], False, id=p.id, marks=p.marks) for p in _formats()]
    + [pytest.param(".db", True, id="db-realtime")],
)
def test_every_format_logs_every_command_of_a_run(tmp_path, suffix, realtime):
    # issue 32 item 3: python-can's SqliteWriter buffers in a thread and its stop() wrote one last
    # batch of 500 frames: a 1 s lock-step run kept 474 of its 1,009 commands in a .db log
    log = tmp_path / f"all{suffix}"
    exp = Experiment(
        MODEL,
        T.by_name("triangle", MODEL, 1.2),
        duration=1.2,
        realtime=realtime,
        bus=BusConfig("virtual", f"canlog-all{suffix}{realtime}"),
        log=log,
    )
    res = run(exp, raise_errors=not realtime)  # real time on a loaded machine may stop: logged too
    n_cmd = sum(m.arbitration_id == CMD for m in can.LogReader(str(log)))
    assert res.node is not None
    assert realtime or res.node.commands > 600  # lock-step: more than one batch of the .db writer
    assert n_cmd == res.node.commands  # every command the node received is in the log


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_a_real_time_runs_log_reads_back_in_time_order(tmp_path, suffix):
    # the in-process node, stepped once per tick, stamped its frames with its own simulated clock
    # (begun at its creation, 0.1 s before the loop's first command): a real-time run's log read
    # back as a clock jumping back at every answer, and kept 4 samples of 999 (hostile test 3)
    log = tmp_path / f"rt{suffix}"
    exp = Experiment(
        MODEL,
        T.by_name("triangle", MODEL, 1.0),
        duration=1.0,
        realtime=True,
        bus=BusConfig("virtual", f"canlog-rt{suffix}"),
        log=log,
    )
    res = run(exp, raise_errors=False)  # a loaded machine may stop it: the log holds what ran
    frames = list(can.LogReader(str(log)))
    stamps = [m.timestamp for m in frames]
    assert stamps == sorted(stamps)  # both directions on one clock
    rec = load_recording(log, model=MODEL)
    assert not any("jumps back" in n for n in rec.notes), rec.notes
    answers = sum(m.arbitration_id == ENC for m in frames)
    assert res.stats.ticks > 100 and rec.t.size >= answers - 2

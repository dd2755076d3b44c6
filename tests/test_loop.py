"""Closed loops over CAN on the simulated node: tracking, faults, safety, recording, CLI."""

import json
import os
import re
import signal
import threading
import time

import numpy as np
import pytest

from firmware_sim.faults import FaultConfig
from hil import trajectories as T
from hil.bus import BusConfig, BusError
from hil.cli import main
from hil.experiment import Experiment, run
from hil.formats import load_recording
from hil.loop import (
    AmplifierFault,
    Interrupted,
    LoopStalled,
    NodeNotFound,
    NonFiniteValue,
    ProtocolMismatch,
    StaleEncoder,
)
from hil.model import load_model
from hil.protocol import STATE_ENABLED

MODEL = load_model()
RES = MODEL.encoder.resolution


def _exp(tmp_path, duration=2.0, name="run", **kw):
    kw.setdefault("bus", BusConfig("virtual", f"loop-{name}-{os.getpid()}"))
    return Experiment(
        MODEL,
        T.by_name("triangle", MODEL, duration),
        duration=duration,
        record=tmp_path / f"{name}.csv",
        **kw,
    )


def _assert_safe(exp, result):
    node = result.node
    assert node.v_out == 0.0, "output not at 0 V after the stop"
    assert node.state != STATE_ENABLED, "output still enabled after the stop"
    rec = load_recording(result.record)
    assert rec.t.size == result.stats.ticks
    side = json.loads(result.record.with_suffix(".json").read_text())
    assert side["rows"] == rec.t.size and "statistics" in side


def test_feedforward_brings_error_to_encoder_resolution(tmp_path):
    exp = _exp(tmp_path, name="ff")
    ff = run(exp)
    _assert_safe(exp, ff)
    fb = run(_exp(tmp_path, name="fb", use_feedforward=False))
    assert ff.stats.stop_reason == "completed" and ff.stats.ticks == 2000
    assert ff.stats.max_abs_error_m <= 4 * RES
    assert ff.stats.rms_error_m <= 1.5 * RES
    assert fb.stats.max_abs_error_m > 500 * RES


def test_lockstep_is_deterministic(tmp_path):
    a = load_recording(run(_exp(tmp_path, 0.5, "a")).record)
    b = load_recording(run(_exp(tmp_path, 0.5, "b")).record)
    np.testing.assert_array_equal(a["u"], b["u"])
    np.testing.assert_array_equal(a["y"], b["y"])


def test_clipping_recorded_and_antiwindup(tmp_path):
    big = T.triangle(30e-6, 1.0, 1.0)  # beyond the stroke at 250 V
    exp = Experiment(MODEL, big, record=tmp_path / "clip.csv", bus=BusConfig("virtual", "clip"))
    res = run(exp)
    rec = load_recording(res.record)
    assert res.stats.clipped > 0 and res.stats.ff_saturated > 0
    assert rec.u.max() == pytest.approx(250.0)
    assert np.all(rec.u <= 250.0)


@pytest.mark.parametrize(
    "fault, check",
    [
        pytest.param(
            # a lost frame costs its own tick: the next one's counter steps by 2 and is taken
            # (MaxDeltaCounter 2); only two lost in a row make a counter rejection
            "drop=0.05",
            lambda s: (
                s.stale_ticks > 20
                and s.rejected.get("counter", 0) < 0.25 * s.stale_ticks
                and s.max_abs_error_m < 100 * RES
            ),
            id="drop-costs-its-own-tick",
        ),
        pytest.param(
            "corrupt=0.05",
            lambda s: s.rejected.get("crc", 0) > 20 and s.max_abs_error_m < 100 * RES,
            id="corrupt-counted-as-crc",
        ),
    ],
)
def test_tolerated_faults_complete_and_are_counted(tmp_path, fault, check):
    exp = _exp(tmp_path, 1.0, fault.split("=")[0], faults=FaultConfig.parse(fault))
    res = run(exp)
    assert res.stats.stop_reason == "completed"
    assert check(res.stats), res.stats
    _assert_safe(exp, res)


@pytest.mark.parametrize(
    "fault, exc, text",
    [
        ("freeze_at=0.3", StaleEncoder, "no valid encoder frame"),
        ("silent_at=0.3", StaleEncoder, "no valid encoder frame"),
        ("amp_fault_at=0.3", AmplifierFault, "AMPLIFIER"),
        ("drop=0.45,seed=1", StaleEncoder, "no valid encoder frame"),  # heavy loss
        ("signal_lost_at=0.3", StaleEncoder, "encoder_flag"),
    ],
)
def test_stopping_faults_stop_safely(tmp_path, fault, exc, text):
    exp = _exp(tmp_path, 1.0, "stop", faults=FaultConfig.parse(fault))
    with pytest.raises(exc, match=text):
        run(exp)
    res = run(exp, raise_errors=False)
    assert isinstance(res.error, exc)
    assert 0 < res.stats.ticks < 1000
    _assert_safe(exp, res)


def test_the_default_stale_limit_is_10_ms_of_ticks_at_least_5(tmp_path):
    from hil.loop import default_stale_ticks

    assert [default_stale_ticks(1 / r) for r in (100, 500, 1000, 2000, 4000)] == [5, 5, 10, 20, 40]
    # a silent node at 2 kHz: the run stops after 20 stale ticks, not 5
    exp = _exp(tmp_path, 1.0, "stale-2k", rate=2000.0, faults=FaultConfig.parse("silent_at=0.3"))
    res = run(exp, raise_errors=False)
    assert isinstance(res.error, StaleEncoder) and "for 21 ticks in a row (10.5 ms)" in str(res.error)


def test_answers_later_than_a_period_are_stale_and_named_at_start_up(tmp_path):
    # the synchronised exchange never uses an answer to an older command: a node whose answers
    # always arrive a tick late is refused at the handshake, with what was seen
    exp = _exp(tmp_path, 0.5, "late", faults=FaultConfig.parse("delay=0.002"))
    res = run(exp, raise_errors=False)
    assert isinstance(res.error, NodeNotFound), res.error
    assert "stale" in str(res.error) and "virtual:loop-late" in str(res.error)
    assert res.stats.ticks == 0 and res.node.v_out == 0.0


class _Poison:
    """Feedforward that misbehaves at a given tick."""

    def __init__(self, at, what):
        self.k, self.at, self.what = 0, at, what

    def step(self, y):
        self.k += 1
        if self.k == self.at:
            if self.what == "nan":
                return float("nan")
            raise KeyboardInterrupt
        return 0.0

    def describe(self):
        return {"kind": "poison"}


@pytest.mark.parametrize("what, exc", [("nan", NonFiniteValue), ("interrupt", Interrupted)])
def test_nan_and_ctrl_c_stop_safely(tmp_path, what, exc):
    exp = _exp(tmp_path, 1.0, what, feedforward=_Poison(300, what))
    res = run(exp, raise_errors=False)
    assert isinstance(res.error, exc)
    assert res.stats.ticks == 299
    _assert_safe(exp, res)


class _Stall:
    """Feedforward whose process stalls (a sleep, as SIGSTOP or a VM pause would) at one tick."""

    def __init__(self, at, seconds):
        self.k, self.at, self.seconds = 0, at, seconds

    def step(self, y):
        self.k += 1
        if self.k == self.at:
            time.sleep(self.seconds)
        return 0.0

    def describe(self):
        return {"kind": "stall"}


@pytest.mark.parametrize("seconds, stops", [(0.09, True), (0.02, False)])
def test_a_stall_of_the_loop_longer_than_the_stale_limit_stops_it(tmp_path, seconds, stops):
    """The tester's SIGSTOP of `hil run`: ticks skipped for longer than the stale limit, and at
    least the contract's 50 ms watchdog, leave the actuator unwatched, so the run stops; a shorter
    stall is counted as missed ticks. (The node serves in its own thread, as `hil sim` or a rig
    does; one stepped in the loop's thread stalls with it and nothing runs unwatched.)"""
    exp = _exp(
        tmp_path, 1.0, f"stall{seconds:g}", feedforward=_Stall(300, seconds), realtime=True, node_thread=True
    )
    res = run(exp, raise_errors=False)
    if stops:
        assert isinstance(res.error, LoopStalled), res.error
        assert "did not run for" in str(res.error) and "limit of 50 (50 ms)" in str(res.error)
        assert 299 <= res.stats.ticks <= 301
        _assert_safe(exp, res)
    else:
        assert res.error is None or not isinstance(res.error, LoopStalled), res.error
        assert res.stats.missed >= 15


def _when_recorded(path, rows: int, pid, sig) -> None:
    """Send `sig` once the recording at `path` holds `rows` rows (it is flushed as written)."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if path.exists() and path.read_text().count("\n") > rows + 1:
            break
        time.sleep(0.01)
    os.kill(pid(), sig)


def test_sigterm_stops_safely(tmp_path):
    exp = _exp(tmp_path, 600.0, "term")
    before = signal.getsignal(signal.SIGTERM)
    timer = threading.Thread(target=_when_recorded, args=(exp.record, 100, os.getpid, signal.SIGTERM))
    timer.start()
    res = run(exp, raise_errors=False)
    timer.join()
    assert res.stats.ticks >= 100  # the signal came while the loop ran, however loaded the machine
    assert isinstance(res.error, Interrupted)
    _assert_safe(exp, res)
    assert signal.getsignal(signal.SIGTERM) == before  # the loop restores the handler


def test_protocol_mismatch_refused(tmp_path, monkeypatch):
    import firmware_sim.node as node_mod

    orig = node_mod.PiezoNode.__init__

    def other_version(self, *a, **k):
        orig(self, *a, **k)
        self.version = 99

    monkeypatch.setattr(node_mod.PiezoNode, "__init__", other_version)
    exp = _exp(tmp_path, 0.5, "mismatch")
    with pytest.raises(ProtocolMismatch, match="version 99"):
        run(exp)
    res = run(exp, raise_errors=False)
    assert isinstance(res.error, ProtocolMismatch)
    assert res.node.v_out == 0.0 and res.stats.ticks == 0


def test_bus_error_mid_run_stops_with_clear_error(tmp_path, monkeypatch):
    import can.interfaces.virtual as virtual

    orig = virtual.VirtualBus.send
    calls = {"n": 0}

    def flaky(self, msg, timeout=None):
        if msg.arbitration_id == 0x100:
            calls["n"] += 1
            if calls["n"] > 200:
                raise can.CanOperationError("transmit buffer full")
        return orig(self, msg, timeout)

    import can

    monkeypatch.setattr(virtual.VirtualBus, "send", flaky)
    res = run(_exp(tmp_path, 1.0, "buserr"), raise_errors=False)
    assert isinstance(res.error, BusError)
    assert "transmit buffer full" in str(res.error)
    assert load_recording(res.record).t.size == res.stats.ticks


def test_realtime_clock_runs_the_same_loop(tmp_path):
    exp = _exp(tmp_path, 0.3, "rt", realtime=True)
    res = run(exp)
    assert res.stats.ticks + res.stats.missed == 300  # every tick run or counted as missed
    rec = load_recording(res.record)
    assert np.all(np.diff(rec.t) > 0) and np.any(rec["u_ff"] != 0)
    _assert_safe(exp, res)


def test_cli_run_json(tmp_path, capsys):
    rec = tmp_path / "cli.csv"
    code = main(["run", "--duration", "0.5", "--record", str(rec), "--json", "--channel", "cli-json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    for key in ("rate_hz", "missed_pct", "jitter_p99_us", "latency_p99_us", "rms_error_m"):
        assert key in out
    assert load_recording(rec).t.size == 500


@pytest.mark.parametrize(
    "args, text",
    [
        (["--model", "nothere.toml"], "nothere.toml"),
        (["--interface", "warpdrive"], "warpdrive"),
        (["--trajectory", "zigzag"], "zigzag"),
        (["--fault", "explode=1"], "explode"),
    ],
)
def test_cli_bad_input_one_line_error(tmp_path, capsys, args, text):
    code = main(["run", "--duration", "0.1", "--record", str(tmp_path / "x.csv"), *args])
    err = capsys.readouterr().err.strip()
    assert code == 2  # bad input, as the README promises
    assert text in err and len(err.splitlines()) == 1


def test_cli_run_stopped_by_fault_exits_nonzero(tmp_path, capsys):
    code = main(
        [
            "run",
            "--duration",
            "1",
            "--record",
            str(tmp_path / "f.csv"),
            "--fault",
            "silent_at=0.2",
            "--channel",
            "cli-fault",
        ]
    )
    assert code == 1
    assert "no valid encoder frame" in capsys.readouterr().err


@pytest.mark.hardware
def test_real_interface_round_trip(tmp_path):
    """On a rig: a short run on the interface named by PIEZO_HIL_INTERFACE/PIEZO_HIL_CHANNEL."""
    bus = BusConfig(os.environ["PIEZO_HIL_INTERFACE"], os.environ.get("PIEZO_HIL_CHANNEL"))
    exp = Experiment(MODEL, T.step(1e-6, 0.5), bus=bus, record=tmp_path / "hw.csv")
    res = run(exp)
    assert res.stats.ticks > 0


def test_cli_refuses_an_unreachable_trajectory_and_warns_when_allowed(tmp_path, capsys):
    traj = tmp_path / "far.csv"
    traj.write_text("t,y_ref\n0,0\n0.1,3e-5\n0.5,3e-5\n")
    args = ["run", "--trajectory", str(traj), "--duration", "0.5", "--record", str(tmp_path / "r.csv")]
    assert main([*args, "--channel", "cli-far"]) == 2  # known before tick 0 (issue 32 item 1)
    assert "far.csv" in capsys.readouterr().err and not (tmp_path / "r.csv").exists()
    assert main([*args, "--channel", "cli-far", "--allow-saturation"]) == 0
    assert "beyond the amplifier" in capsys.readouterr().err


def test_cli_sim_runs_the_node_on_its_own_clock(capsys):
    assert main(["sim", "--duration", "0.05", "--channel", "cli-sim"]) == 0
    err = capsys.readouterr().err
    assert "bus virtual:cli-sim" in err and "piezo node simulator" in err
    assert main(["sim", "--duration", "0.05", "--fault", "nonsense=1"]) == 2


def test_handshake_failure_names_the_bus_and_counts_crc_failures(tmp_path):
    exp = _exp(tmp_path, 0.2, "crcfail", faults=FaultConfig.parse("corrupt=1.0"))
    res = run(exp, raise_errors=False)
    assert isinstance(res.error, NodeNotFound)
    text = str(res.error)
    assert "virtual:loop-crcfail" in text
    # heartbeats came but failed their CRC: said so, by frame name, never "no heartbeat"
    assert "no Heartbeat" not in text and "no valid answer" in text
    n_hb = int(re.search(r"no valid Heartbeat \((\d+) seen: \1 failed the CRC\)", text).group(1))
    assert n_hb >= 9  # one at start, then every 100 ms of the 1 s handshake
    assert re.search(rf"frames seen: Heartbeat {n_hb} \({n_hb} failed the CRC\)", text), text
    n_enc = re.search(r"EncoderPosition (\d+) \(0 valid answers; \1 failed the CRC\)", text)
    n_st = re.search(r"AmpStatus (\d+) \(\1 failed the CRC\)", text)
    assert int(n_enc.group(1)) > 900 and int(n_st.group(1)) >= 90, text  # each of 1 s failed


def test_node_on_its_own_thread_answers_each_command(tmp_path):
    exp = _exp(tmp_path, 0.5, "thread", realtime=True, node_thread=True, stale_ticks=100)
    res = run(exp)
    s = res.stats
    assert s.stop_reason == "completed" and s.ticks + s.missed == 500
    assert s.stale_ticks < 0.5 * s.ticks and s.rejected.get("counter", 0) == 0
    _assert_safe(exp, res)


def test_can_log_pairs_each_answer_with_its_command_and_the_csv_lags_one_tick(tmp_path):
    from hil.canlog import read_can_log

    exp = _exp(tmp_path, 0.3, "pairs", log=tmp_path / "pairs.asc")
    run(exp)
    csv, log = load_recording(exp.record), read_can_log(tmp_path / "pairs.asc", MODEL)
    assert json.loads(exp.record.with_suffix(".json").read_text())["y_lag_samples"] == 1
    assert log.meta["y_lag_samples"] == 0
    # the CSV's (u[k-1], y[k]) are the log's (u, y): the answer of tick k to the command of k-1
    csv_pairs = set(zip(np.round(csv.u[:-1], 3), np.round(csv.y[1:] / RES), strict=True))
    log_pairs = set(zip(np.round(log.u, 3), np.round(log.y / RES), strict=True))
    assert len(csv_pairs) > 200 and csv_pairs <= log_pairs


def _second_node(channel: str, delay: float = 0.0):
    """Another simulated node on the same bus, serving on its own thread after ``delay`` [s]."""
    from firmware_sim.node import PiezoNode
    from hil.bus import open_bus

    bus = open_bus(BusConfig("virtual", channel), preserve_timestamps=True)
    node = PiezoNode(MODEL, bus, seed=7)
    timer = threading.Timer(delay, node.start)
    timer.start()

    def close():
        timer.cancel()
        node.stop()
        bus.shutdown()

    return node, close


def test_a_second_node_answering_is_named_at_start_up_before_anything_is_driven(tmp_path):
    from hil.errors import SecondNode

    exp = _exp(tmp_path, 0.5, "two-nodes", realtime=True, node_thread=True, stale_ticks=100)
    other, close = _second_node(exp.bus.channel)
    try:
        res = run(exp, raise_errors=False)
    finally:
        close()
    assert isinstance(res.error, SecondNode), res.error
    assert "more than one node answers on virtual:loop-two-nodes" in str(res.error)
    assert res.stats.ticks == 0  # stopped in the handshake: nothing was ever enabled
    assert other.state != STATE_ENABLED and res.node.state != STATE_ENABLED and res.node.v_out == 0.0


def test_a_second_node_appearing_mid_run_stops_it(tmp_path):
    from hil.errors import SecondNode

    # real time, three threads in one process: where the VM stalls the process for longer than the
    # stale limit (seen here: 334 ms), the run stops first as LoopStalled, a true stop of another
    # cause; then the claim is tried once more on a new run
    for attempt in range(2):
        exp = _exp(tmp_path, 3.0, f"late-node-{attempt}", realtime=True, node_thread=True, stale_ticks=100)
        other, close = _second_node(exp.bus.channel, delay=1.5)  # the handshake is long over
        try:
            res = run(exp, raise_errors=False)
        finally:
            close()
        if not isinstance(res.error, LoopStalled):
            break
    assert isinstance(res.error, SecondNode), res.error
    assert res.stats.ticks > 100 and res.stats.rejected.get("second_answer", 0) > 20
    _assert_safe(exp, res)


@pytest.mark.parametrize("rate", [700.0, 2000.0, 4000.0])
def test_the_reference_is_sampled_at_the_loop_rate_not_stair_stepped(tmp_path, rate):
    """A triangle run at 2 kHz changed only every second tick (sampled at 1 kHz, then held)."""
    exp = _exp(tmp_path, 1.0, f"rate-{int(rate)}", rate=rate)
    res = run(exp)
    y_ref = load_recording(res.record).columns["y_ref"]
    dt = 1.0 / rate
    top = T.by_name("triangle", MODEL, 1.0).y.max()
    k = np.arange(y_ref.size)
    slope = top / 0.25  # a 1 s run's triangle has a 0.5 s period: up in 0.25 s [m/s]
    rising = k * dt < 0.25 - dt
    assert np.count_nonzero(np.diff(y_ref[rising]) == 0) == 0
    assert np.allclose(y_ref[rising], slope * k[rising] * dt, rtol=0, atol=1e-12)


def test_a_staircase_jumps_at_its_hold_boundaries_at_any_rate():
    st = T.piecewise_constant([0.0, 1e-6, 2e-6], 0.1)
    for dt in (1e-3, 5e-4, 1.0 / 700):
        y = st.sample(dt, 0.3)
        t = np.arange(y.size) * dt
        expected = np.where(t + 1e-12 < 0.1, 0.0, np.where(t + 1e-12 < 0.2, 1e-6, 2e-6))
        assert np.array_equal(y, expected)


def test_a_node_losing_most_answers_is_refused_at_start_up_with_what_it_got(tmp_path):
    exp = _exp(tmp_path, 1.0, "lossy", faults=FaultConfig.parse("drop=0.9,seed=3"))
    res = run(exp, raise_errors=False)
    assert isinstance(res.error, NodeNotFound) and res.stats.ticks == 0
    assert re.match(
        r"no 5 valid answers in a row \(EncoderPosition; at most [0-4]\) from the piezo node", str(res.error)
    )
    assert res.node.state != STATE_ENABLED


def test_a_start_up_failure_keeps_its_rejections_in_the_statistics(tmp_path):
    exp = _exp(tmp_path, 0.5, "late-stats", faults=FaultConfig.parse("delay=0.002"))
    res = run(exp, raise_errors=False)
    assert isinstance(res.error, NodeNotFound)
    n = int(re.search(r"(\d+) stale", str(res.error)).group(1))
    assert res.stats.ticks == 0 and res.stats.rejected.get("stale") == n > 100, (res.stats.rejected, n)


def test_a_late_answer_16_commands_old_is_stale_not_a_duplicate_nor_a_second_node():
    """The SyncCounter has 4 bits: an answer naming the last answered command is a duplicate
    only shortly after that answer; 16 commands later it is a late answer (wrapped counter)."""
    import can

    from hil.bus import open_bus
    from hil.clocks import LockStepClock
    from hil.node_link import NodeLink
    from hil.protocol import Codec

    codec = Codec()
    bus = open_bus(BusConfig("virtual", "wrap-labels"))
    try:
        link = NodeLink(bus, LockStepClock(1e-3, lambda: None), codec)  # the exchange with one node
        enc = codec.fast_encoder("EncoderPosition")
        counter = iter(range(1000))

        def answer(sync: int) -> bool:
            data = enc(
                PositionCounts=0, SignalLost=0, Overspeed=0, SyncCounter=sync, Counter=next(counter) & 0xF
            )
            return link.handle(can.Message(arbitration_id=0x102, data=data, is_extended_id=False))

        link.send(0.0, 0)  # command 0
        assert answer(0)  # taken
        link.send(0.0, 0)  # command 1
        assert not answer(0)  # the same command answered again, at once: a duplicate
        assert link.e2e.rejected == {"duplicate": 1}
        for _ in range(16):  # commands 2..17, none answered
            link.send(0.0, 0)
        assert not answer(0)  # command 16's answer, 2 commands late: its counter wrapped to 0
        assert link.e2e.rejected == {"duplicate": 1, "stale": 1} and link.second_answers == 0
    finally:
        bus.shutdown()


class _OtherHost:
    """Another host on the bus: disabled 0 V commands every millisecond, from its own thread."""

    def __init__(self, channel: str, delay: float = 0.0, after_commands: int = 0):
        import can

        from hil.bus import open_bus
        from hil.protocol import Codec

        self.bus = open_bus(BusConfig("virtual", channel))
        self.enc = Codec().fast_encoder("AmpCommand")
        self.stop = threading.Event()
        self.can = can
        self.thread = threading.Thread(target=self._serve, args=(delay, after_commands), daemon=True)
        self.thread.start()

    def _serve(self, delay: float, after_commands: int) -> None:
        self.stop.wait(delay)
        seen = 0  # the other host's commands heard so far: start only once its loop runs, whatever the load
        while seen < after_commands and not self.stop.is_set():
            msg = self.bus.recv(0.05)
            seen += msg is not None and msg.arbitration_id == 0x100
        k = 0
        while not self.stop.wait(1e-3):
            data = self.enc(VoltageSetpoint=0.0, OutputEnable=0, CyclePeriod=1e-3, Counter=k & 0xF)
            self.bus.send(self.can.Message(arbitration_id=0x100, data=data, is_extended_id=False))
            k += 1

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        self.bus.shutdown()


def test_another_host_on_the_bus_is_found_before_this_one_sends_anything(tmp_path):
    import can

    from hil.errors import SecondHost

    log = tmp_path / "listen.blf"
    exp = _exp(tmp_path, 0.5, "other-host", realtime=True, node_thread=True, log=log)
    other = _OtherHost(exp.bus.channel)
    try:
        res = run(exp, raise_errors=False)
    finally:
        other.close()
    assert isinstance(res.error, SecondHost), res.error
    assert "another host sends commands on virtual:loop-other-host" in str(res.error)
    sent = [m for m in can.LogReader(str(log)) if not m.is_rx]
    assert res.stats.ticks == 0 and sent == []  # listened, found it, never talked


def test_another_host_starting_mid_run_stops_the_run_safely(tmp_path):
    from hil.errors import SecondHost

    exp = _exp(tmp_path, 2.0, "host-late", realtime=True, node_thread=True, stale_ticks=100)
    other = _OtherHost(exp.bus.channel, after_commands=400)
    try:
        res = run(exp, raise_errors=False)
    finally:
        other.close()
    assert isinstance(res.error, SecondHost), res.error
    assert res.stats.ticks > 300
    _assert_safe(exp, res)


def test_a_node_reporting_disabled_while_driven_stops_the_run(tmp_path, monkeypatch):
    """A node that no longer applies the commands (its output disabled behind the loop's back)."""
    from firmware_sim.node import PiezoNode
    from hil.errors import NodeDisabled

    real = PiezoNode._apply

    def disables_itself_after_0_3_s(self, fields):
        if self.t > 0.3:  # from here on the node keeps its output off, whatever it is told
            self.state, self.v_cmd = 0, 0.0
            return True
        return real(self, fields)

    monkeypatch.setattr(PiezoNode, "_apply", disables_itself_after_0_3_s)
    exp = _exp(tmp_path, 1.0, "disabled")
    res = run(exp, raise_errors=False)
    assert isinstance(res.error, NodeDisabled), res.error
    assert 300 <= res.stats.ticks < 340  # two status frames (10 ms apart) after it went off


def test_the_recording_marks_held_samples_and_the_statistics_are_over_the_fresh_ones(tmp_path):
    exp = _exp(tmp_path, 1.0, "fresh-col", faults=FaultConfig.parse("drop=0.2,seed=6"), stale_ticks=50)
    res = run(exp)
    rec = load_recording(res.record)
    fresh = rec.columns["fresh"]
    assert set(np.unique(fresh)) == {0.0, 1.0}
    assert np.count_nonzero(fresh == 0) == res.stats.stale_ticks > 50
    e = rec.columns["e"][fresh == 1]
    assert res.stats.rms_error_m == pytest.approx(float(np.sqrt(np.mean(e * e))), rel=1e-9)
    assert res.stats.max_abs_error_m == pytest.approx(float(np.max(np.abs(e))), rel=1e-9)
    assert res.stats.bus_load_base_bps == 1e6  # no bit rate configured: the load's base is stated
    held = np.flatnonzero(fresh == 0)
    held = held[held > 0]
    assert np.array_equal(rec.y[held], rec.y[held - 1])  # a held row repeats the last measurement


def test_a_node_whose_status_stops_coming_is_stopped_after_100_ms(tmp_path, monkeypatch):
    """Without a valid AmpStatus the node's faults and enable state are unknown."""
    from firmware_sim.node import PiezoNode
    from hil.errors import StatusLost

    real = PiezoNode.send_status
    monkeypatch.setattr(PiezoNode, "send_status", lambda self: real(self) if self.t < 0.3 else None)
    exp = _exp(tmp_path, 1.0, "status-lost")
    res = run(exp, raise_errors=False)
    assert isinstance(res.error, StatusLost), res.error
    assert re.match(
        r"no valid AmpStatus from the node on virtual:loop-status-lost\S* for 10\d ms", str(res.error)
    )
    assert 380 <= res.stats.ticks <= 420
    _assert_safe(exp, res)


def test_start_up_needs_a_status_and_says_what_the_node_complains_of(tmp_path, monkeypatch):
    from firmware_sim.node import PiezoNode
    from hil.protocol import FAULT_BAD_CRC

    monkeypatch.setattr(PiezoNode, "_handle_command", lambda self, data: self._reject(FAULT_BAD_CRC))
    res = run(_exp(tmp_path, 0.3, "complains"), raise_errors=False)
    assert isinstance(res.error, NodeNotFound), res.error
    assert "the node's AmpStatus says FaultCode BAD_CRC" in str(res.error)
    assert "it rejects this host's commands" in str(res.error)
    monkeypatch.setattr(PiezoNode, "send_status", lambda self: None)
    res = run(_exp(tmp_path, 0.3, "no-status"), raise_errors=False)
    assert isinstance(res.error, NodeNotFound) and str(res.error).startswith(
        "no AmpStatus and no valid answer"
    )


def test_rejections_and_bus_load_agree_with_the_can_log(tmp_path):
    """The run's rejection counts and frame rate, recounted from its CAN log with the contract's
    rules as dbc/README.md spells them (CRC-8 over the id and the first 7 bytes, a 4-bit counter
    that steps by 1 or 2 from the last frame whose CRC held), every frame of the node counted."""
    import can
    import cantools

    from tests.conformance_node import frame_crc

    log = tmp_path / "c.asc"
    exp = Experiment(
        MODEL,
        T.by_name("triangle", MODEL, 3.0),
        duration=3.0,
        faults=FaultConfig.parse("drop=0.15,corrupt=0.05,seed=3"),
        log=log,
        stale_ticks=1000,
    )
    res = run(exp, raise_errors=False)
    assert res.error is None, res.error
    db = cantools.database.load_file("dbc/piezo_hil.dbc")
    frames = list(can.LogReader(str(log)))
    cmd = db.get_message_by_name("AmpCommand")
    # the loop's part: up to its last enabled command (the frames after its stop are logged only)
    enabled = [m for m in frames if m.arbitration_id == 0x100 and cmd.decode(m.data)["OutputEnable"]]
    t_end = max(m.timestamp for m in enabled)
    crc = counter = 0
    last: dict[int, int] = {}
    for m in frames:
        if not m.is_rx or m.arbitration_id not in (0x101, 0x102, 0x1F0, 0x1F1) or m.timestamp > t_end:
            continue
        data = bytes(m.data)
        if data[7] != frame_crc(m.arbitration_id, data):
            crc += 1
            continue
        ctr = db.get_message_by_frame_id(m.arbitration_id).decode(data)["Counter"]
        prev = last.get(m.arbitration_id)
        last[m.arbitration_id] = ctr
        counter += prev is not None and (ctr - prev) % 16 not in (1, 2)
    assert crc > 10 and counter > 10  # the faults bit, on every frame
    s = res.stats
    assert (s.rejected.get("crc", 0), s.rejected.get("counter", 0)) == (crc, counter), s.rejected
    # frames per second: every frame both ways over the ticks' time
    t = [m.timestamp for m in frames]
    logged = len(frames) / (max(t) - min(t))
    assert s.frames_per_s == pytest.approx(logged, rel=0.03), (s.frames_per_s, logged)

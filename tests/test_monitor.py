"""``hil monitor``: the snapshot mode against the simulated node and a loop publishing LoopStatus."""

import json

import can
import numpy as np
import pytest

from firmware_sim.node import PiezoNode
from hil import protocol as P
from hil import trajectories as T
from hil.bus import BusConfig, drain, open_bus
from hil.cli import main
from hil.experiment import Experiment, run
from hil.formats import load_recording
from hil.model import load_model
from hil.monitor import Monitor, one_line, render

MODEL = load_model()
RES = MODEL.encoder.resolution
CODEC = P.Codec()


@pytest.fixture
def rig():
    """A host bus, the node's bus and a listener's bus on one virtual channel."""
    cfg = BusConfig("virtual", "monitor-rig")
    buses = [open_bus(cfg), open_bus(cfg, preserve_timestamps=True), open_bus(cfg)]
    yield buses
    for b in buses:
        b.shutdown()


def _cmd(bus, volts, counter, enable=1):
    data = CODEC.fast_encoder("AmpCommand")(
        VoltageSetpoint=volts, OutputEnable=enable, CyclePeriod=1e-3, Counter=counter
    )
    bus.send(
        can.Message(arbitration_id=CODEC.message("AmpCommand").frame_id, data=data, is_extended_id=False)
    )


def test_snapshot_equals_what_the_node_sent(rig):
    host, node_bus, listen = rig
    node = PiezoNode(MODEL, node_bus, 1e-3, codec=CODEC)
    mon = Monitor(resolution=RES)
    sent = []  # every frame the node put on the bus, as the host receives them
    volts = np.concatenate([np.linspace(0, 180, 150), np.full(50, 180.0)])
    for k, v in enumerate(volts):
        _cmd(host, float(v), k & 0xF)
        node.step()
        sent += drain(host)
    mon.feed_all(drain(listen))
    snap = mon.snapshot()
    last = {}
    for m in sent:
        last[CODEC.by_id[m.arbitration_id].name] = CODEC.decode(CODEC.by_id[m.arbitration_id].name, m.data)
    assert snap["position"]["counts"] == last["EncoderPosition"]["PositionCounts"]
    assert snap["position"]["m"] == pytest.approx(last["EncoderPosition"]["PositionCounts"] * RES)
    assert snap["node"]["output_voltage_V"] == pytest.approx(last["AmpStatus"]["OutputVoltage"])
    assert snap["node"]["output_voltage_V"] == pytest.approx(node.v_out, abs=1e-3)
    assert snap["node"]["state"] == "ENABLED" and node.state == P.STATE_ENABLED
    assert snap["node"]["fault"] == "NONE" and snap["node"]["layout_id_ok"] is True
    assert snap["command"]["setpoint_V"] == pytest.approx(180.0) and snap["command"]["count"] == 200
    # rates from the node's own time stamps: an answer per command, status every 10 ms, heartbeat
    # every 100 ms (and one at start)
    for name in ("EncoderPosition", "AmpStatus", "Heartbeat"):
        stamps = [m.timestamp for m in sent if CODEC.by_id[m.arbitration_id].name == name]
        expected = (len(stamps) - 1) / (stamps[-1] - stamps[0])
        assert snap["rates_hz"][name] == pytest.approx(expected, rel=1e-9), name
    assert snap["rates_hz"]["EncoderPosition"] == pytest.approx(1000.0, rel=1e-4)
    assert snap["rates_hz"]["AmpStatus"] == pytest.approx(100.0, rel=1e-4)
    assert snap["rejected"] == {"crc": 0, "counter": 0, "dlc": 0, "range": 0}
    assert snap["stale_ticks"] == 0 and snap["loop"]["tracking_error_m"] is None
    json.dumps(snap)  # plain data
    text = "\n".join(render(snap))
    assert "ENABLED" in text and "EncoderPosition" in text
    assert f"{last['EncoderPosition']['PositionCounts'] * RES * 1e6:.4f} um" in text
    assert "stale=0" in one_line(snap)


def test_rejected_frames_by_reason_and_stale_ticks(rig):
    host, node_bus, listen = rig
    node = PiezoNode(MODEL, node_bus, 1e-3, codec=CODEC)
    mon = Monitor(resolution=RES)
    enc_id = CODEC.message("EncoderPosition").frame_id
    good = None
    for k in range(30):
        _cmd(host, 10.0, k & 0xF)
        node.step()
        good = [m for m in drain(host) if m.arbitration_id == enc_id][-1]
    bad_crc = bytearray(good.data)
    bad_crc[0] ^= 0x01
    # raw value beyond the DBC's [-250, 250] V, with a valid CRC and the next counter
    cmd = CODEC.message("AmpCommand")
    raw = bytearray((300_000).to_bytes(3, "little") + bytes([1, 0, 0, 30 & 0xF, 0]))
    raw[7] = P.frame_crc(cmd, raw)
    for fid, data in ((enc_id, bad_crc), (enc_id, good.data[:7]), (cmd.frame_id, raw)):
        host.send(can.Message(arbitration_id=fid, data=bytes(data), is_extended_id=False))
    # two commands with no encoder frame between them: one stale tick
    _cmd(host, 10.0, 31 & 0xF)
    _cmd(host, 10.0, 32 & 0xF)
    node.step()
    mon.feed_all(drain(listen))
    snap = mon.snapshot()
    assert snap["rejected"] == {"crc": 1, "counter": 0, "dlc": 1, "range": 1}
    assert snap["rejected_by_message"] == {"EncoderPosition": 2, "AmpCommand": 1}
    assert snap["stale_ticks"] == 1
    # the node refused the same command for the same reason
    assert node.rejected == 1 and node.fault_code == P.FAULT_OUT_OF_RANGE


def test_tracking_error_of_a_running_loop(tmp_path):
    cfg = BusConfig("virtual", "monitor-loop")
    listen = open_bus(cfg)
    try:
        exp = Experiment(
            MODEL,
            T.by_name("triangle", MODEL, 0.5),
            duration=0.5,
            bus=cfg,
            record=tmp_path / "run.csv",
            publish_status=True,
        )
        res = run(exp)
        mon = Monitor(resolution=RES, window=10.0)
        mon.feed_all(drain(listen))
    finally:
        listen.shutdown()
    snap = mon.snapshot()
    rec = load_recording(res.record)
    e_published = rec["e"][9::10]  # LoopStatus every 10 ms at 1 kHz: after ticks 10, 20, ...
    assert snap["loop"]["tracking_error_m"] == pytest.approx(e_published[-1], abs=1e-10)
    assert snap["loop"]["reference_m"] == pytest.approx(rec["y_ref"][9::10][-1], abs=1e-9)
    assert snap["loop"]["max_abs_error_m"] == pytest.approx(np.max(np.abs(e_published)), abs=1e-10)
    assert snap["loop"]["rms_error_m"] == pytest.approx(np.sqrt(np.mean(e_published**2)), abs=1e-10)
    assert snap["rejected"] == {"crc": 0, "counter": 0, "dlc": 0, "range": 0}
    assert snap["command"]["count"] >= res.stats.ticks


def test_cli_monitor_once_json(capsys):
    # nobody on the bus: the snapshot still comes, and it is said that nothing was heard (exit 1;
    # issue 32 item 18: no bus line, exit 0)
    assert main(["monitor", "--once", "--json", "--duration", "0.05", "--channel", "monitor-cli"]) == 1
    out = capsys.readouterr()
    snap = json.loads(out.out)
    assert snap["frames"] == 0 and snap["node"]["state"] is None
    assert "hil monitor: bus virtual:monitor-cli" in out.err
    assert "nothing heard on virtual:monitor-cli" in out.err
    assert main(["monitor", "--once", "--duration", "0", "--channel", "monitor-cli"]) == 2
    assert "--duration: must be > 0" in capsys.readouterr().err


def test_cli_monitor_lines_without_a_terminal(capsys):
    """Live mode against a node on its own clock: one line per interval when stdout is no tty."""
    cfg = BusConfig("virtual", "monitor-live")
    node_bus = open_bus(cfg, preserve_timestamps=True)
    node = PiezoNode(MODEL, node_bus, 1e-3, codec=CODEC)
    node.start()
    try:
        code = main(["monitor", "--duration", "0.6", "--interval", "0.2", "--channel", "monitor-live"])
    finally:
        node.stop()
        node_bus.shutdown()
    assert code == 0
    out = capsys.readouterr()
    assert "hil monitor: bus virtual:monitor-live" in out.err and "nothing heard" not in out.err
    lines = out.out.strip().splitlines()
    assert len(lines) >= 2
    # no loop, no commands: the node answers none, but its status and heartbeat keep coming
    assert "state=DISABLED" in lines[-1] and "AmpStatus=" in lines[-1]
    assert "AmpStatus=0 " not in lines[-1]


@pytest.mark.parametrize(
    "opts, published",
    [pytest.param([], True, id="default"), pytest.param(["--no-status"], False, id="no-status")],
)
def test_real_time_runs_publish_loop_status_unless_told(tmp_path, opts, published):
    cfg = BusConfig("virtual", "monitor-rt")
    listen = open_bus(cfg)
    try:
        args = [
            "run",
            "--realtime",
            "--duration",
            "0.2",
            "--record",
            str(tmp_path / "r.csv"),
            "--channel",
            "monitor-rt",
        ]
        main(args + opts)
        ids = {m.arbitration_id for m in drain(listen)}
    finally:
        listen.shutdown()
    assert CODEC.message("EncoderPosition").frame_id in ids
    assert (CODEC.message("LoopStatus").frame_id in ids) == published


def test_a_new_run_restarting_its_counter_is_not_a_rejection(tmp_path):
    """Two runs one after the other: each host starts its counter at 0 with disabled commands."""
    cfg = BusConfig("virtual", "monitor-two-runs")
    listen = open_bus(cfg)
    mon = Monitor(resolution=RES)
    try:
        for _ in range(2):
            run(Experiment(MODEL, T.by_name("step", MODEL, 0.137), duration=0.137, bus=cfg))
            mon.feed_all(drain(listen))
    finally:
        listen.shutdown()
    snap = mon.snapshot()
    assert snap["rejected"] == {"crc": 0, "counter": 0, "dlc": 0, "range": 0}
    assert snap["command"]["count"] > 2 * 137


def test_two_nodes_on_the_bus_are_warned_of(rig):
    """Two simulated nodes answering one host: twice the status and answer rates, named."""
    host, node_bus, listener = rig
    second_bus = open_bus(BusConfig("virtual", "monitor-rig"), preserve_timestamps=True)
    try:
        nodes = [PiezoNode(MODEL, node_bus, 1e-3, seed=1), PiezoNode(MODEL, second_bus, 1e-3, seed=2)]
        mon = Monitor(CODEC, RES, window=10.0)
        wall = 0.0
        for k in range(300):
            _cmd(host, 5.0, k & 0xF)
            for n in nodes:
                n.step()
            wall += 1e-3
            for msg in drain(listener):
                mon.feed(msg, wall=wall)
            drain(host)
        warnings = mon.snapshot(now=wall)["warnings"]
        assert any(w.startswith("AmpStatus at") and "more than one node" in w for w in warnings), warnings
        assert any("more than one node answers" in w for w in warnings), warnings
        assert "WARNING" in one_line(mon.snapshot(now=wall))
    finally:
        second_bus.shutdown()
    one = Monitor(CODEC, RES, window=10.0)  # and one node alone: no warning
    wall = 0.0
    for k in range(300):
        _cmd(host, 5.0, k & 0xF)
        nodes[0].step()
        wall += 1e-3
        for msg in drain(listener):
            one.feed(msg, wall=wall)
    assert one.snapshot(now=wall)["warnings"] == []


def test_scaled_signals_are_shown_at_their_resolution():
    """``uptime_s`` printed as 20.200000000000003 (202 * 0.1): each value is rounded to its
    signal's resolution (the DBC's scale), in the snapshot, its JSON and the view."""
    codec = P.Codec()
    data = codec.encode(
        "Heartbeat",
        {
            "ProtocolVersion": 2,
            "LayoutId": codec.layout_id,
            "MinCyclePeriod": 0.000999,
            "Uptime": 20.2,
            "Counter": 0,
        },
    )
    assert codec.decode("Heartbeat", data)["Uptime"] != 20.2  # the float product: what was shown
    mon = Monitor()
    mon.feed(can.Message(timestamp=1.0, arbitration_id=codec.message("Heartbeat").frame_id, data=data))
    snap = mon.snapshot()
    assert snap["node"]["uptime_s"] == 20.2 and snap["signals"]["Heartbeat"]["Uptime"] == 20.2
    assert snap["signals"]["Heartbeat"]["MinCyclePeriod"] == 0.000999
    text = json.dumps(snap)
    assert '"uptime_s": 20.2' in text and "20.2000" not in text


def test_a_model_of_another_encoder_than_the_nodes_is_warned_of(rig):
    """The monitor scaled the counts with its --model's encoder while the node's NodeInfo said
    another: positions off by a factor, shown without a word (hil run refuses the same)."""
    host, node_bus, listen = rig
    node = PiezoNode(MODEL, node_bus, 1e-3, codec=CODEC)
    for k in range(300):  # a heartbeat and its NodeInfo come every 100 ms
        _cmd(host, 10.0, k & 0xF)
        node.step()
    frames = drain(listen)
    same, other = Monitor(resolution=RES), Monitor(resolution=2 * RES)
    same.feed_all(frames)
    other.feed_all(frames)
    assert not [w for w in same.snapshot()["warnings"] if "NodeInfo" in w]
    (w,) = [w for w in other.snapshot()["warnings"] if "NodeInfo" in w]
    assert "off by a factor 0.5" in w, w

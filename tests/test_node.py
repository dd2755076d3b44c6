"""The simulated actuator node on the virtual bus: commands, watchdog, rejections, fault injection."""

import itertools

import can
import numpy as np
import pytest

from firmware_sim.faults import FaultConfig
from firmware_sim.node import PiezoNode
from hil import protocol as P
from hil.bus import BusConfig, drain, open_bus
from hil.hysteresis import PrandtlIshlinskii
from hil.model import load_model

CODEC = P.Codec()
_chan = itertools.count()


class Host:
    """A minimal host: sends commands, decodes what the node sends."""

    def __init__(self, model=None, faults=None, dt=1e-3, **node_kw):
        ch = f"node-test-{next(_chan)}"
        self.bus = open_bus(BusConfig("virtual", ch))
        self.node_bus = open_bus(BusConfig("virtual", ch))
        self.model = model or load_model()
        self.node = PiezoNode(self.model, self.node_bus, dt, faults=faults, **node_kw)
        self.counter = 0
        self.enc = CODEC.fast_encoder("AmpCommand")
        self.ids = {CODEC.message(n).frame_id: n for n in P.LOOP_FRAMES}

    def send(self, volts=0.0, enable=1, counter=None, data=None):
        if data is None:
            c = self.counter if counter is None else counter
            data = self.enc(VoltageSetpoint=volts, OutputEnable=enable, Counter=c)
            self.counter = (c + 1) & 0xF
        self.bus.send(can.Message(arbitration_id=0x100, data=data, is_extended_id=False))

    def tick(self, n=1):
        frames = []
        for _ in range(n):
            self.node.step()
            frames += drain(self.bus)
        return [(self.ids.get(m.arbitration_id), m) for m in frames]

    def status(self):
        self.node.send_status()
        self.node._flush()
        for name, m in self.tick(0) + [(self.ids.get(m.arbitration_id), m) for m in drain(self.bus)]:
            if name == "AmpStatus":
                return CODEC.decode("AmpStatus", m.data)
        raise AssertionError("no status frame")

    def close(self):
        self.bus.shutdown()
        self.node_bus.shutdown()


@pytest.fixture
def host():
    h = Host()
    yield h
    h.close()


def test_node_answers_each_command_and_publishes_status_and_heartbeat(host):
    frames, sent = [], []
    for k in range(20):
        host.send(1.0, counter=(5 + k) & 0xF)  # any start counter: the first command sets it
        sent.append((5 + k) & 0xF)
        frames += host.tick()
    names = [n for n, _ in frames]
    answers = [CODEC.decode("EncoderPosition", m.data) for n, m in frames if n == "EncoderPosition"]
    assert [a["SyncCounter"] for a in answers] == sent  # one answer per command, in order
    assert names.count("AmpStatus") == 2  # 10 ms cycle time at 1 ms ticks
    hb = [m for n, m in frames if n == "Heartbeat"][0]
    sig = CODEC.decode("Heartbeat", hb.data)
    assert sig["ProtocolVersion"] == CODEC.version and sig["LayoutId"] == CODEC.layout_id
    assert sig["MinCyclePeriod"] == pytest.approx(host.node.min_period)
    assert host.node.rejected == 0
    assert "EncoderPosition" not in [n for n, _ in host.tick(5)]  # no command, no answer


def test_no_command_no_answer_and_physics_follow_the_commands_period(host):
    assert [n for n, _ in host.tick(5) if n == "EncoderPosition"] == []
    assert host.node.t == 0.0
    enc = CODEC.fast_encoder("AmpCommand")
    for k in range(4):
        host.send(data=enc(VoltageSetpoint=0.0, OutputEnable=1, CyclePeriod=5e-4, Counter=k))
        host.tick()
    assert host.node.dt == pytest.approx(5e-4) and host.node.t == pytest.approx(2e-3)


def test_first_command_after_start_or_disable_is_not_rejected_for_its_counter(host):
    host.send(10.0, counter=11)  # a new host starting at any counter
    host.tick()
    assert host.node.state == P.STATE_ENABLED and host.node.rejected == 0
    host.send(0.0, enable=0, counter=3)  # a disabled command re-synchronises the counter
    host.tick()
    host.send(10.0, counter=4)
    host.tick()
    assert host.node.state == P.STATE_ENABLED and host.node.rejected == 0


def test_node_applies_commands_through_the_physics(host):
    pi = PrandtlIshlinskii(host.model.thresholds, host.model.weights)
    volts = [0.0, 50.0, 120.0, 200.0, 100.0, -30.0]
    for v in volts:
        host.send(v)
        host.tick()
    frames = [m for n, m in host.tick(0)]
    expected = pi.simulate(np.array(volts))[-1]
    assert host.node.v_out == pytest.approx(-30.0)
    counts = round(expected / host.model.encoder.resolution)
    host.send(-30.0)
    last = [m for n, m in host.tick() if n == "EncoderPosition"][-1]
    assert CODEC.decode("EncoderPosition", last.data)["PositionCounts"] == counts
    assert frames == []


def test_watchdog_disables_and_latches_until_enable_edge(host):
    host.send(100.0)
    host.tick()
    assert host.node.state == P.STATE_ENABLED
    host.tick(60)  # no command for 60 ms > 50 ms watchdog
    st = host.status()
    assert st["State"] == P.STATE_FAULT and st["FaultCode"] == P.FAULT_WATCHDOG
    assert host.node.v_out == 0.0
    host.send(100.0, enable=1)  # still enabled: no edge, stays latched
    host.tick()
    assert host.node.state == P.STATE_FAULT and host.node.v_out == 0.0
    host.send(0.0, enable=0)
    host.tick()
    host.send(100.0, enable=1)  # the 0 -> 1 edge re-enables
    host.tick()
    assert host.node.state == P.STATE_ENABLED and host.node.v_out == pytest.approx(100.0)


@pytest.mark.parametrize(
    "make, code",
    [
        pytest.param(
            lambda h: h.send(300.0, data=bytes(h.enc(VoltageSetpoint=0.0, Counter=0)[:7])),
            P.FAULT_BAD_DLC,
            id="short-frame",
        ),
        pytest.param(
            lambda h: h.send(data=bytes([0, 0, 0, 1, 0, 0, 0, 0x55])), P.FAULT_BAD_CRC, id="bad-crc"
        ),
        pytest.param(lambda h: h.send(10.0, counter=9), P.FAULT_BAD_COUNTER, id="counter-jump"),
    ],
)
def test_bad_commands_rejected_and_shown_in_status(host, make, code):
    host.send(20.0)
    host.tick()
    make(host)
    host.tick()
    st = host.status()
    assert st["FaultCode"] == code
    assert st["RejectedCount"] == 1
    assert host.node.v_out == pytest.approx(20.0)  # the bad command was not applied


def test_out_of_range_command_rejected():
    model = load_model()
    model.amplifier.v_max = 100.0  # a smaller amplifier than the DBC's range
    h = Host(model)
    try:
        h.send(50.0)
        h.tick()
        h.send(150.0)
        h.tick()
        st = h.status()
        assert st["FaultCode"] == P.FAULT_OUT_OF_RANGE
        assert h.node.v_out == pytest.approx(50.0)
    finally:
        h.close()


def test_amplifier_clip_slew_and_dac():
    model = load_model()
    model.amplifier.slew_rate = 10_000.0  # V/s: 10 V per 1 ms tick
    model.amplifier.dac_resolution = 0.5
    h = Host(model)
    try:
        outs = []
        for _ in range(5):
            h.send(33.3)
            h.tick()
            outs.append(h.node.v_out)
        assert outs == pytest.approx([10.0, 20.0, 30.0, 33.5, 33.5])
    finally:
        h.close()


@pytest.mark.parametrize(
    "bandwidth, damping, poles_hz",
    [
        (80.0, 0.0, [-80.0]),  # one real pole
        (120.0, 0.7, [120.0 * (-0.7 + 0.714143j), 120.0 * (-0.7 - 0.714143j)]),  # a complex pair
        (np.sqrt(60.0 * 360.0), 210.0 / np.sqrt(60.0 * 360.0), [-60.0, -360.0]),  # two real poles
    ],
)
def test_the_amplifiers_low_pass_is_the_continuous_one_sampled(bandwidth, damping, poles_hz):
    """``bandwidth`` and ``damping``: the continuous low-pass, written here from its poles and
    simulated by ``scipy.signal.lsim`` (the input linear between samples), not as the recursion
    under test; ``step`` and the compiled record agree."""
    from scipy.signal import lsim

    from hil.model import Amplifier
    from hil.physics import AmplifierModel

    dt = 1e-3
    t = np.arange(0.0, 0.3, dt)
    u = np.cumsum(np.random.default_rng(3).normal(0.0, 1.0, t.size))  # a random walk [V]
    roots = 2 * np.pi * np.asarray(poles_hz)
    den = np.real(np.poly(roots))
    _, y, _ = lsim(([den[-1]], den), u - u[0], t)
    amp = Amplifier(v_min=-1e3, v_max=1e3, bandwidth=float(bandwidth), damping=float(damping))
    v = AmplifierModel(amp, dt).apply(u)
    assert np.max(np.abs(v - (y + u[0]))) <= 1e-6 * np.ptp(u)
    stepped = AmplifierModel(amp, dt)
    stepped.apply(u[:1])  # at rest at the first command, as the record starts
    assert np.allclose([stepped.step(x) for x in u[1:]], v[1:], rtol=0, atol=1e-12 * np.ptp(u))


@pytest.mark.parametrize(
    "bandwidth, damping", [(80.0, 0.0), (1e-5, 0.0), (60.0, 0.7), (300.0, 2.0), (0.5, 5.0)]
)
def test_the_low_pass_coefficients_are_scipys_first_order_hold(bandwidth, damping):
    """``lowpass`` writes the first-order-hold sampling out (it is computed at every point of the
    diagnosis's search); it must be ``scipy.signal.cont2discrete(..., "foh")``'s."""
    from scipy.signal import cont2discrete

    from hil.physics.amplifier import lowpass

    w = 2 * np.pi * bandwidth
    num, den = ([w * w], [1.0, 2 * damping * w, w * w]) if damping else ([w], [1.0, w])
    bd, ad, _ = cont2discrete((num, den), 1e-3, method="foh")
    b, a = lowpass(bandwidth, damping, 1e-3)
    np.testing.assert_allclose(b[: bd.size], np.ravel(bd), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(a[: len(ad)], ad, rtol=1e-9, atol=1e-15)


def _encoder_frames(h, n, volts=10.0):
    got = []
    for _ in range(n):
        h.send(volts)
        got += [m for name, m in h.tick() if name == "EncoderPosition"]
    return got


def test_fault_drop():
    h = Host(faults=FaultConfig(drop=0.3, seed=1))
    try:
        n = len(_encoder_frames(h, 400))
        assert 220 < n < 340
    finally:
        h.close()


def test_fault_delay_and_jitter():
    h = Host(faults=FaultConfig(delay=0.003, jitter=0.002, seed=2))
    try:
        h.send(10.0)
        frames = [m for name, m in h.tick(3) if name == "EncoderPosition"]
        assert frames == []  # nothing arrives before 3 ms
        h.send(10.0)
        arrived = [m for name, m in h.tick(3) if name == "EncoderPosition"]
        assert 1 <= len(arrived) <= 3  # the first frames arrive between 3 and 6 ms
        assert len(_encoder_frames(h, 30)) >= 25  # up to 5 ms in flight
    finally:
        h.close()


def test_fault_corrupt_frames_fail_crc():
    h = Host(faults=FaultConfig(corrupt=0.5, seed=3))
    dec = CODEC.fast_decoder("EncoderPosition")
    try:
        frames = _encoder_frames(h, 200)
        bad = sum(dec(bytes(m.data)) is None for m in frames)
        assert 60 < bad < 140
        assert bad <= h.node.faults.corrupted  # status and heartbeat frames are corrupted too
    finally:
        h.close()


def test_fault_freeze_repeats_the_same_frame():
    h = Host(faults=FaultConfig(freeze_at=0.005))
    try:
        frames = _encoder_frames(h, 20, volts=100.0)
        tail = {bytes(m.data) for m in frames[6:]}
        assert len(tail) == 1
    finally:
        h.close()


def test_fault_silent_and_amp_fault():
    h = Host(faults=FaultConfig(silent_at=0.005))
    try:
        assert len(_encoder_frames(h, 20)) == 4
    finally:
        h.close()
    h = Host(faults=FaultConfig(amp_fault_at=0.005))
    try:
        _encoder_frames(h, 10, volts=50.0)
        st = h.status()
        assert st["State"] == P.STATE_FAULT and st["FaultCode"] == P.FAULT_AMPLIFIER
        assert h.node.v_out == 0.0
    finally:
        h.close()


def test_fault_config_parse():
    cfg = FaultConfig.parse("drop=0.1,delay=0.002,silent_at=3,seed=4")
    assert cfg.drop == 0.1 and cfg.delay == 0.002 and cfg.silent_at == 3.0 and cfg.seed == 4
    with pytest.raises(ValueError, match="bad fault"):
        FaultConfig.parse("explode=1")
    with pytest.raises(ValueError, match="fraction"):
        FaultConfig.parse("drop=2")


def test_node_serves_on_the_wall_clock_answering_each_command():
    import threading

    h = Host()
    stop = threading.Event()
    th = threading.Thread(target=h.node.serve, args=(stop,), daemon=True)
    th.start()
    try:
        got = []
        for k in range(30):
            h.send(5.0, counter=k & 0xF)
            m = None
            while m is None or m.arbitration_id != 0x102:
                m = h.bus.recv(2.0)
                assert m is not None, "no answer"
            got.append(CODEC.decode("EncoderPosition", m.data)["SyncCounter"])
        assert got == [k & 0xF for k in range(30)]
        assert h.node.ticks == 30 and h.node.v_out == pytest.approx(5.0)
    finally:
        stop.set()
        th.join(2)
        h.close()


def test_a_failed_send_while_serving_is_counted_and_the_node_serves_on():
    import threading

    h = Host()
    real_send = h.node.bus.send
    failures = iter(range(3))

    def flaky_send(msg, timeout=None):
        if next(failures, None) is not None:  # the first three sends fail (a full TX queue)
            raise can.CanOperationError("transmit buffer full")
        real_send(msg, timeout)

    h.node.bus.send = flaky_send
    stop = threading.Event()
    th = threading.Thread(target=h.node.serve, args=(stop,), daemon=True)
    th.start()
    try:
        got = []
        for k in range(10):
            if not th.is_alive():
                break
            h.send(5.0, counter=k & 0xF)
            for _ in range(50):  # the answer, past status and heartbeat frames
                m = h.bus.recv(0.1)
                if m is not None and m.arbitration_id == 0x102:
                    got.append(CODEC.decode("EncoderPosition", m.data)["SyncCounter"])
                    break
        assert th.is_alive() and h.node.bus_errors >= 1
        assert got[-5:] == [5, 6, 7, 8, 9]  # answering again after the failures
    finally:
        stop.set()
        th.join(2)
        h.close()


def test_a_latched_watchdog_fault_keeps_its_code_whatever_is_rejected_after(host):
    host.send(100.0)
    host.tick()
    host.tick(60)  # no command for 60 ms: the watchdog trips
    host.send(100.0, counter=9)  # after the silence: the E2E initial state takes its counter
    host.tick()
    host.send(100.0, counter=3)  # then one out of step (another host's, say): rejected
    host.tick()
    st = host.status()
    assert st["State"] == P.STATE_FAULT and st["FaultCode"] == P.FAULT_WATCHDOG
    assert host.node.rejected >= 1

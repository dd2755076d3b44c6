"""python-can's bus options, all of them: fields, free keywords, the user's python-can configuration
(a real config file and ``can.rc``), bit timings; the bus named before anything moves; bus load."""

import argparse
import json

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.bus import BusConfig, BusError, open_bus, parse_option
from hil.cli import main
from hil.errors import BadInput
from hil.protocol import Codec
from hil.stats import bus_load_warning, loop_frames_per_s


@pytest.fixture
def no_user_config(monkeypatch, tmp_path):
    """No python-can configuration but what a test writes: ``HOME`` in tmp, no ``CAN_*`` variables."""
    monkeypatch.setenv("HOME", str(tmp_path))
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(can, "rc", {})
    monkeypatch.setattr(can.util, "CONFIG_FILES", ["~/.canrc"])
    return tmp_path


@given(st.integers(-(2**40), 2**40))
def test_bus_option_integers_parse_as_integers(n):
    assert parse_option(f"rx_queue_size={n}") == ("rx_queue_size", n)
    assert parse_option(f"x={hex(n)}") == ("x", n)


@pytest.mark.parametrize(
    "text, value",
    [
        ("fd=true", True),
        ("fd=False", False),
        ("sjw_abr=4", 4),
        ("sample_point=87.5", 87.5),
        ("serial=none", None),
        ("app_name=CANalyzer", "CANalyzer"),
        ('can_filters=[{"can_id": 258, "can_mask": 2047}]', [{"can_id": 258, "can_mask": 2047}]),
    ],
)
def test_bus_option_values(text, value):
    key, got = parse_option(text)
    assert key == text.split("=")[0] and got == value and type(got) is type(value)


@pytest.mark.parametrize("text", ["fd", "=3", "two words=1", "interface=pcan", "can_filters=[1,"])
def test_bad_bus_option_is_named(text):
    with pytest.raises(BadInput, match="--bus-option"):
        parse_option(text)


def test_python_can_config_file_passes_everything_to_the_bus(no_user_config):
    (no_user_config / ".canrc").write_text(
        "[default]\ninterface = virtual\nchannel = cfg-file\nbitrate = 500000\nfd = True\n"
        "data_bitrate = 2000000\nrx_queue_size = 7\n"
    )
    cfg = BusConfig().resolved()
    assert (cfg.interface, cfg.channel, cfg.bitrate) == ("virtual", "cfg-file", 500000)
    assert cfg.options == {"fd": True, "data_bitrate": 2000000, "rx_queue_size": 7}
    bus = open_bus(BusConfig())
    try:
        assert bus.queue.maxsize == 7  # the back-end keyword reached the bus
    finally:
        bus.shutdown()
    # an option given wins over the file's; another interface ignores the file
    assert BusConfig(options={"fd": False}).resolved().options["fd"] is False
    assert BusConfig("virtual", "x").resolved().options == {}


def test_without_a_configuration_the_bus_is_the_virtual_one(no_user_config, monkeypatch):
    assert BusConfig().resolved() == BusConfig("virtual", "piezo-hil", None)
    monkeypatch.setattr(can, "rc", {"interface": "socketcan", "channel": "can1"})
    assert BusConfig().resolved() == BusConfig("socketcan", "can1", None)
    assert BusConfig(channel="can7").resolved().channel == "can7"


def test_a_configuration_naming_no_interface_applies_to_the_one_given(no_user_config, monkeypatch):
    monkeypatch.setenv("CAN_CONFIG", json.dumps({"port": 43999, "fd": False}))
    assert BusConfig().resolved().interface == "virtual"
    cfg = BusConfig("udp_multicast", "239.74.163.11").resolved()
    assert cfg.options == {"port": 43999, "fd": False, "hop_limit": 0}
    monkeypatch.setenv("CAN_CONFIG", json.dumps({"interface": "pcan", "port": 43999}))
    # another bus's keys do not apply; the hop limit is ours
    assert BusConfig("udp_multicast", "239.74.163.11").resolved().options == {"hop_limit": 0}


def test_python_can_rc_reaches_a_real_back_end(no_user_config, monkeypatch):
    pytest.importorskip("msgpack")
    monkeypatch.setattr(can, "rc", {"interface": "udp_multicast", "channel": "239.74.163.9", "fd": False})
    bus = open_bus(BusConfig())
    try:
        assert bus.protocol == can.CanProtocol.CAN_20  # fd = False honoured
    finally:
        bus.shutdown()
    bus = open_bus(BusConfig(options={"fd": True}))
    try:
        assert bus.protocol == can.CanProtocol.CAN_FD
    finally:
        bus.shutdown()


def test_a_python_can_config_section_is_chosen_by_context(no_user_config):
    (no_user_config / ".canrc").write_text(
        "[default]\ninterface = virtual\nchannel = a\n[rig]\ninterface = virtual\nchannel = b\nfd = True\n"
    )
    assert BusConfig().resolved().channel == "a"
    rig = BusConfig(context="rig").resolved()
    assert rig.channel == "b" and rig.options == {"fd": True}


def test_config_naming_an_unknown_interface_is_an_error(no_user_config):
    (no_user_config / ".canrc").write_text("[default]\ninterface = warpdrive\n")
    with pytest.raises(BusError, match="warpdrive"):
        BusConfig().resolved()


def test_bit_timing_keys_become_a_python_can_timing(no_user_config):
    keys = {"f_clock": 8_000_000, "brp": 1, "tseg1": 13, "tseg2": 2, "sjw": 1, "nof_samples": 1}
    cfg = BusConfig("virtual", "t", options=keys).resolved()
    assert isinstance(cfg.options["timing"], can.BitTiming)
    assert cfg.nominal_bitrate == 500_000 == cfg.options["timing"].bitrate
    assert "f_clock" not in cfg.options


def test_run_records_the_full_bus_and_names_it_first(no_user_config, tmp_path, capsys):
    rec = tmp_path / "r.csv"
    argv = ["run", "--duration", "0.2", "--record", str(rec), "--channel", "opts", "--bitrate", "1000000"]
    argv += ["--data-bitrate", "2000000", "--bus-option", "app_name=CANalyzer", "--bus-option", "sjw_abr=4"]
    assert main(argv) == 0
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("hil run: bus virtual:opts at 1 Mbit/s") and "simulated" in err[0]
    assert not any("warning" in line for line in err)  # about 23 % of 1 Mbit/s
    bus = json.loads(rec.with_suffix(".json").read_text())["bus"]
    want = {"interface": "virtual", "channel": "opts", "bitrate": 1000000, "fd": True}
    assert bus == {**want, "data_bitrate": 2000000, "app_name": "CANalyzer", "sjw_abr": 4}


@pytest.mark.parametrize(
    "argv",
    [
        pytest.param(["run", "--duration", "0.1", "--record", "r.csv"], id="run"),
        pytest.param(["tune", "spring", "--out", "t", "--no-progress"], id="tune"),
    ],
)
def test_a_bus_that_is_not_the_simulator_is_said_so_before_anything_moves(
    no_user_config, monkeypatch, capsys, argv
):
    pytest.importorskip("msgpack")
    monkeypatch.chdir(no_user_config)
    code = main([*argv, "--interface", "udp_multicast", "--channel", "239.74.163.10"])
    err = capsys.readouterr().err.splitlines()
    assert code == 1  # nobody answers on that group
    assert (
        f"hil {argv[0]}: bus udp_multicast:239.74.163.10" in err[0]
        and "NOT the in-process simulator" in err[0]
    )
    assert "stopped" in err[-1]


def test_bus_load_above_70_percent_warns(no_user_config, tmp_path, capsys):
    fps = loop_frames_per_s(1000.0, Codec())
    assert bus_load_warning(fps, 1_000_000) is None
    assert "above 70 %" in bus_load_warning(fps, 125_000)
    argv = ["run", "--duration", "0.2", "--record", str(tmp_path / "r.csv"), "--channel", "slow"]
    assert main([*argv, "--bitrate", "125000", "--json"]) == 0
    out = capsys.readouterr()
    warning = [line for line in out.err.splitlines() if "warning" in line]
    # before the run the estimate, after it what the run counted: both name the bit rate
    assert len(warning) == 2 and all("of 125 kbit/s" in w for w in warning), warning
    assert "expected bus load" in warning[0] and "measured bus load" in warning[1]
    measured = json.loads(out.out)["frames_per_s"]
    # the estimate is what the loop then sends (lock-step: no LoopStatus frames)
    lockstep = loop_frames_per_s(1000.0, Codec(), status=False)
    assert measured == pytest.approx(lockstep, rel=0.05) and lockstep == pytest.approx(fps - 100)


def test_description_names_what_python_can_fills_in():
    # the first line a command prints says which multicast group and port it is on, so two
    # rigs on one machine can be told apart (and kept apart by their port)
    text = BusConfig("udp_multicast").describe()
    group = can.interfaces.udp_multicast.UdpMulticastBus.DEFAULT_GROUP_IPv6
    here = "hop_limit=0: this machine only"
    assert text == f"udp_multicast:{group} (default channel, {here}, default port=43113)"
    text = BusConfig("udp_multicast", "239.74.163.3", options={"port": 45000}).describe()
    assert text == "udp_multicast:239.74.163.3 (hop_limit=0: this machine only, port=45000)"


def test_a_user_canrc_holding_a_hop_limit_is_read_only_where_asked(no_user_config):
    """A user's ``~/.canrc`` with ``hop_limit = 0`` (a safety net for udp_multicast) is honoured when
    read, and an explicit hop limit of the configuration or of ``--bus-option`` is the user's."""
    (no_user_config / ".canrc").write_text("[default]\ninterface = udp_multicast\nhop_limit = 0\n")
    assert BusConfig().resolved().options["hop_limit"] == 0
    (no_user_config / ".canrc").write_text("[default]\ninterface = udp_multicast\nhop_limit = 1\n")
    assert BusConfig().resolved().options["hop_limit"] == 1  # python-can parses it as an integer


@pytest.mark.parametrize("asked, hops", [({}, 0), ({"hop_limit": 1}, 1), ({"hop_limit": 3}, 3)])
def test_udp_multicast_stays_on_this_machine_unless_the_user_gives_a_hop_limit(asked, hops):
    cfg = BusConfig("udp_multicast", "239.74.163.14", options=asked).resolved()
    assert cfg.options["hop_limit"] == hops
    assert BusConfig("udp_multicast", "239.74.163.14", options=asked).as_dict()["hop_limit"] == hops
    assert "hop_limit" not in BusConfig("virtual").resolved().options  # only udp_multicast has one


def test_the_bus_the_cli_opens_on_udp_multicast_sends_with_ttl_0(udp_multicast_stays_on_this_machine):
    """The socket itself, as ``hil monitor`` / ``hil run`` open it (``open_bus`` on the options the
    command line gives): its IP_MULTICAST_TTL is 0, so the kernel delivers each frame to this
    machine's sockets and transmits none."""
    from conftest import multicast_hops

    from hil.cli.common import bus_args, bus_config

    parser = argparse.ArgumentParser()
    bus_args(parser)
    argv = ["--interface", "udp_multicast", "--channel", "239.74.163.15", "--bus-option", "port=43997"]
    args = parser.parse_args(argv)
    bus = open_bus(bus_config(args))
    try:
        assert multicast_hops(bus._multicast._socket) == 0
        bus.send(can.Message(arbitration_id=0x7FF, data=b"\x00", is_extended_id=False))
    finally:
        bus.shutdown()
    assert udp_multicast_stays_on_this_machine() == [("239.74.163.15:43997", 0)]


def test_udp_multicast_without_msgpack_names_the_extra_that_installs_it(no_user_config, monkeypatch):
    """A wheel installed without the ``udp`` extra: python-can refuses udp_multicast ("msgpack not
    installed"); the error says which of our extras brings it."""
    utils = pytest.importorskip("can.interfaces.udp_multicast.utils")
    monkeypatch.setattr(utils, "msgpack", None)
    with pytest.raises(BusError, match=r"msgpack not installed.*piezo-hil\[udp\]"):
        open_bus(BusConfig("udp_multicast", "239.74.163.12"))


def test_udp_multicast_does_not_hand_a_bus_its_own_frames_back():
    """The multicast loopback echoes every datagram to its sender; python-can documents
    udp_multicast's receive_own_messages as off: the bus drops its own, another bus gets them."""
    pytest.importorskip("msgpack")
    import random

    from hil.bus import open_bus
    from hil.udp_echo import EchoFreeUdpMulticastBus

    rnd = random.Random()
    cfg = BusConfig(
        "udp_multicast",
        f"239.74.{rnd.randrange(1, 255)}.{rnd.randrange(1, 255)}",
        options={"port": rnd.randrange(20000, 60000)},
    )
    a, b = open_bus(cfg), open_bus(cfg)
    try:
        assert isinstance(a, EchoFreeUdpMulticastBus) and a._multicast.hop_limit == 0
        frame = can.Message(arbitration_id=0x100, data=bytes(range(8)), is_extended_id=False)
        a.send(frame)
        a.send(frame)  # the same bytes twice: two echoes to drop, two frames for the other bus
        got = [b.recv(2.0), b.recv(2.0)]
        assert all(
            m is not None and m.arbitration_id == 0x100 and bytes(m.data) == bytes(range(8)) for m in got
        )
        assert a.recv(0.2) is None and a.echoes_dropped == 2
        b.send(can.Message(arbitration_id=0x102, data=b"\x01" * 8, is_extended_id=False))
        back = a.recv(2.0)
        assert back is not None and back.arbitration_id == 0x102
        assert b.recv(0.2) is None and b.echoes_dropped == 1
    finally:
        a.shutdown()
        b.shutdown()

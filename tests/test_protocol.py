"""The DBC, the codec's fast path against cantools, E2E checks and the bus."""

import logging

import can
import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil import protocol as P
from hil.bus import BusConfig, BusError, drain, open_bus

CODEC = P.Codec()


def test_dbc_loads_strictly_in_cantools_and_has_cycle_times():
    db = cantools.database.load_file(str(P.REPO_DBC), strict=True)
    for name in P.LOOP_FRAMES:
        msg = db.get_message_by_name(name)
        assert msg.length == 8
        if name == "EncoderPosition":  # the answer to each command: event-driven
            assert msg.send_type == "Event" and not msg.cycle_time
        else:
            assert msg.cycle_time and msg.cycle_time > 0
    assert P.protocol_version(db) == 3


def test_layout_id_attribute_follows_the_layout():
    db = P.load_database()
    assert P.layout_id(db) == P.layout_fingerprint(db), (
        f'frame layouts changed: set BA_ "LayoutId" {P.layout_fingerprint(db)}; in the DBC '
        "(and bump ProtocolVersion and dbc/README.md)"
    )


def test_dbc_loads_in_canmatrix_without_warnings(caplog):
    canmatrix_formats = pytest.importorskip("canmatrix.formats")
    with caplog.at_level(logging.WARNING):
        matrix = canmatrix_formats.loadp_flat(str(P.REPO_DBC))
    assert {f.name for f in matrix.frames} >= set(P.LOOP_FRAMES)
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_value_table_constants_match_dbc():
    status = CODEC.message("AmpStatus")
    states = {str(v): k for k, v in status.get_signal_by_name("State").choices.items()}
    assert states == {"DISABLED": P.STATE_DISABLED, "ENABLED": P.STATE_ENABLED, "FAULT": P.STATE_FAULT}
    faults = {str(v): k for k, v in status.get_signal_by_name("FaultCode").choices.items()}
    assert faults["WATCHDOG"] == P.FAULT_WATCHDOG
    assert faults["OUT_OF_RANGE"] == P.FAULT_OUT_OF_RANGE
    assert faults["BAD_CRC"] == P.FAULT_BAD_CRC
    assert faults["BAD_COUNTER"] == P.FAULT_BAD_COUNTER
    assert faults["BAD_DLC"] == P.FAULT_BAD_DLC
    assert faults["AMPLIFIER"] == P.FAULT_AMPLIFIER


def test_command_resolution_and_encoder_range():
    sp = CODEC.message("AmpCommand").get_signal_by_name("VoltageSetpoint")
    assert sp.scale <= 0.01 and sp.minimum <= -250 and sp.maximum >= 250
    pos = CODEC.message("EncoderPosition").get_signal_by_name("PositionCounts")
    counts_200um = 200e-6 / (0.5e-6 / 4096)
    assert pos.minimum <= -counts_200um and pos.maximum >= counts_200um


def _signal_strategy(sig):
    if sig.name == "CRC":
        return st.just(0)
    if sig.scale == 1 and sig.offset == 0:
        return st.integers(int(sig.minimum), int(sig.maximum))
    lo = round((sig.minimum - sig.offset) / sig.scale)
    hi = round((sig.maximum - sig.offset) / sig.scale)
    return st.integers(lo, hi).map(lambda raw: raw * sig.scale + sig.offset)


def _frame_values(name):
    msg = CODEC.message(name)
    return st.fixed_dictionaries({s.name: _signal_strategy(s) for s in msg.signals if s.name != "CRC"})


@pytest.mark.parametrize("name", P.LOOP_FRAMES)
@given(data=st.data())
def test_fast_path_equals_cantools(name, data):
    values = data.draw(_frame_values(name))
    fast = CODEC.fast_encoder(name)(**values)
    slow = CODEC.encode(name, values)
    assert fast == slow
    decoded = CODEC.fast_decoder(name)(slow)
    ref = CODEC.decode(name, slow)
    for sig_name, value in zip(CODEC.signal_names(name), decoded, strict=True):
        assert value == pytest.approx(ref[sig_name], abs=1e-9), sig_name
    assert ref["CRC"] == P.frame_crc(CODEC.message(name), slow)


def test_fast_decoder_rejects_bad_crc_and_dlc():
    enc = CODEC.fast_encoder("EncoderPosition")
    dec = CODEC.fast_decoder("EncoderPosition")
    frame = bytearray(enc(PositionCounts=1234, Counter=3))
    assert dec(bytes(frame))[0] == 1234
    for bit in range(64):
        bad = bytearray(frame)
        bad[bit // 8] ^= 1 << (bit % 8)
        assert dec(bytes(bad)) is None, f"single bit flip {bit} not caught"
    assert dec(bytes(frame[:7])) is None


def test_crc_differs_between_frames_with_same_payload():
    a = CODEC.fast_encoder("AmpStatus")(State=1, Counter=1)
    cmd = CODEC.message("AmpCommand")
    assert P.frame_crc(cmd, a) != a[7]


def test_encoder_refuses_out_of_range_setpoint():
    enc = CODEC.fast_encoder("AmpCommand")
    with pytest.raises(P.ProtocolError, match="VoltageSetpoint"):
        enc(VoltageSetpoint=300.0, OutputEnable=1, Counter=0)
    with pytest.raises(P.ProtocolError, match="cannot encode"):
        CODEC.encode("AmpCommand", {"VoltageSetpoint": 300.0, "OutputEnable": 1, "Counter": 0})
    with pytest.raises(P.ProtocolError, match="no message"):
        CODEC.message("Nope")


def test_e2e_counter_takes_one_lost_frame_rejects_repeats_and_larger_skips_and_resyncs():
    rx = P.E2EReceiver()
    assert rx.check_counter(1, 14)
    assert rx.check_counter(1, 15)
    assert rx.check_counter(1, 0)  # wraps mod 16
    assert rx.check_counter(1, 2)  # one lost between: the frame is good (MaxDeltaCounter 2)
    assert rx.lost == 1
    assert not rx.check_counter(1, 5)  # two lost: rejected
    assert rx.check_counter(1, 6)  # judged against the rejected one
    assert not rx.check_counter(1, 6)  # a repeat
    assert not rx.check_counter(1, 5)  # an old frame (step 15)
    assert rx.rejected["counter"] == 3 and rx.accepted == 5
    strict = P.E2EReceiver(max_delta=1)
    assert strict.check_counter(2, 0) and not strict.check_counter(2, 2)
    with pytest.raises(ValueError, match="max_delta"):
        P.E2EReceiver(max_delta=0)


@given(st.lists(st.integers(0, 15), min_size=2, max_size=40))
def test_e2e_counter_accepts_exactly_steps_of_one_or_two(counters):
    rx = P.E2EReceiver()
    got = [rx.check_counter(7, c) for c in counters]
    want = [True] + [(b - a) % 16 in (1, 2) for a, b in zip(counters, counters[1:], strict=False)]
    assert got == want


def test_bad_dbc_refused(tmp_path):
    p = tmp_path / "bad.dbc"
    p.write_text("this is not a dbc")
    with pytest.raises(P.ProtocolError, match="bad.dbc"):
        P.load_database(p)
    with pytest.raises(P.ProtocolError, match="not found"):
        P.load_database(tmp_path / "missing.dbc")


def test_bus_defaults_to_virtual_and_round_trips_every_frame():
    cfg = BusConfig(interface="virtual", channel="test-roundtrip")
    a, b = open_bus(cfg), open_bus(cfg)
    try:
        for name in P.LOOP_FRAMES:
            msg = CODEC.message(name)
            data = CODEC.fast_encoder(name)(Counter=5)
            a.send(can.Message(arbitration_id=msg.frame_id, data=data, is_extended_id=False))
            got = drain(b)
            assert len(got) == 1 and got[0].arbitration_id == msg.frame_id
            assert CODEC.decode(name, got[0].data)["Counter"] == 5
        # error frames are filtered before decoding
        a.send(can.Message(arbitration_id=0, is_error_frame=True))
        assert drain(b) == []
    finally:
        a.shutdown()
        b.shutdown()


def test_unknown_interface_is_named():
    with pytest.raises(BusError, match="warpdrive"):
        open_bus(BusConfig(interface="warpdrive", channel="x"))


def test_unopenable_interface_is_named():
    with pytest.raises(BusError, match="socketcan:nosuchcan0"):
        open_bus(BusConfig(interface="socketcan", channel="nosuchcan0"))


def _readme_vectors():
    """The test vectors of dbc/README.md: (frame, {signal: physical value}, data bytes)."""
    text = (P.REPO_DBC.parent / "README.md").read_text()
    block = text.split("## Test vectors", 1)[1].split("\n## ", 1)[0]
    units = {"V": 1.0, "us": 1e-6, "s": 1.0}
    out = []
    for line in block.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 3 or not cells[2].startswith("`"):
            continue
        name, fid = cells[0].split()
        values = {}
        for item in cells[1].split(", "):
            sig, value, *unit = item.split()
            values[sig] = float(value) * (units[unit[0]] if unit else 1.0)
        out.append((name, int(fid, 16), values, bytes.fromhex(cells[2].strip("`"))))
    return out


def test_readme_test_vectors_match_the_codec_and_cover_every_frame():
    vectors = _readme_vectors()
    assert {name for name, *_ in vectors} == set(P.LOOP_FRAMES) | {"NodeInfo"}
    stride = P.node_id_stride(CODEC.db)
    assert stride == 32 and P.max_nodes(CODEC.db) == 4
    nodes = set()
    for name, fid, values, data in vectors:
        node, rest = divmod(fid - CODEC.message(name).frame_id, stride)
        assert rest == 0 and 0 <= node < 4, (name, hex(fid))
        nodes.add(node)
        codec = CODEC.for_node(node)  # node n's frames: the DBC's ids plus 0x20 n
        msg = codec.message(name)
        assert msg.frame_id == fid
        assert set(values) == set(CODEC.signal_names(name)) - {"CRC"}, name
        assert codec.encode(name, values) == data, name
        assert codec.fast_encoder(name)(**values) == data, name
        assert data[7] == P.crc8(fid.to_bytes(2, "little") + data[:7])  # the CRC as the text says
    assert nodes == {0, 1}
    assert P.crc8(b"123456789") == 0x4B  # the CRC-8 SAE J1850 check value


def test_node_ids_shift_every_frame_and_no_two_nodes_share_an_id():
    """Node n's frames have the DBC's ids plus 0x20 n (``NodeIdStride``), for the four node ids
    (``MaxNodes``), without a collision; the CRC covers the id, so node 1's command fails node 0's
    CRC; a fifth node id is refused by name."""
    ids = {}
    for n in range(4):
        c = CODEC.for_node(n)
        for m in c.db.messages:
            assert m.frame_id == CODEC.message(m.name).frame_id + 0x20 * n
            assert m.frame_id not in ids, (m.name, n, ids.get(m.frame_id))
            ids[m.frame_id] = (m.name, n)
    one = CODEC.for_node(1)
    data = one.fast_encoder("AmpCommand")(VoltageSetpoint=1.0, OutputEnable=1, CyclePeriod=1e-3, Counter=1)
    assert one.fast_decoder("AmpCommand")(data) is not None
    assert CODEC.fast_decoder("AmpCommand")(data) is None
    with pytest.raises(P.ProtocolError, match="node ids 0 to 3"):
        P.Codec(node_id=4)


def test_a_version_2_node_is_accepted_as_node_0_only():
    assert CODEC.accepts(3, CODEC.layout_id) and CODEC.accepts(2, P.V2_LAYOUT_ID)
    assert not CODEC.accepts(2, CODEC.layout_id) and not CODEC.accepts(3, P.V2_LAYOUT_ID)
    assert not CODEC.for_node(1).accepts(2, P.V2_LAYOUT_ID)


def test_readme_states_the_dbc_attributes():
    text = (P.REPO_DBC.parent / "README.md").read_text()
    db = P.load_database()
    assert f"**{P.layout_id(db)}**" in text and f"protocol version {P.protocol_version(db)}" in text


def test_dbc_readme_names_each_value_as_the_dbc_does():
    """``FaultCode BAD_CRC (3)`` stood in the text while the DBC says BAD_CRC = 4: every
    ``NAME (N)`` of a signal's value in dbc/README.md is the DBC's (the DBC is the one truth)."""
    import re

    db = P.load_database()
    values: dict[str, set[int]] = {}
    for msg in db.messages:
        for sig in msg.signals:
            for n, name in (sig.choices or {}).items():
                values.setdefault(str(name), set()).add(int(n))
    said = re.findall(r"\b([A-Z][A-Z_]+) \((\d+)\)", (P.REPO_DBC.parent / "README.md").read_text())
    said = [(name, int(n)) for name, n in said if name in values]
    assert ("BAD_CRC", 4) in said
    assert [(name, n) for name, n in said if n not in values[name]] == []

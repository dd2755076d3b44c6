#!/usr/bin/env python
"""Codec and bus timing: microseconds per encode and decode (cantools and the generated fast path,
and their ratio), and the host -> node -> host round trip on the virtual bus (p50, p99).

Goal (issue 3): the fast path at least 5x cantools and under 2 us per frame.
"""

from __future__ import annotations

import argparse
import json
import time

import can
import numpy as np

from firmware_sim.node import PiezoNode
from hil import protocol as P
from hil.bus import BusConfig, open_bus
from hil.model import load_model


def per_call_us(fn, n):
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def main() -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--roundtrips", type=int, default=2000)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    codec = P.Codec()
    n = a.n
    res: dict = {"frames": {}}
    values = {
        "AmpCommand": {"VoltageSetpoint": 123.456, "OutputEnable": 1, "CyclePeriod": 0.001, "Counter": 7},
        "EncoderPosition": {
            "PositionCounts": -123456,
            "SignalLost": 0,
            "Overspeed": 0,
            "SyncCounter": 6,
            "Counter": 7,
        },
    }
    for name, vals in values.items():
        msg = codec.message(name)
        fast_enc, fast_dec = codec.fast_encoder(name), codec.fast_decoder(name)
        data = fast_enc(**vals)
        full = {"CRC": 0, **vals}

        def ct_encode(msg=msg, full=full):
            b = bytearray(msg.encode(full))
            b[7] = P.frame_crc(msg, b)

        def ct_decode(msg=msg, data=data):
            d = msg.decode(data, decode_choices=False)
            if d["CRC"] != P.frame_crc(msg, data):
                raise AssertionError

        r = {
            "cantools_encode_us": per_call_us(ct_encode, n),
            "cantools_decode_us": per_call_us(ct_decode, n),
            "fast_encode_us": per_call_us(lambda fast_enc=fast_enc, vals=vals: fast_enc(**vals), n),
            "fast_decode_us": per_call_us(lambda fast_dec=fast_dec, data=data: fast_dec(data), n),
        }
        r["encode_ratio"] = r["cantools_encode_us"] / r["fast_encode_us"]
        r["decode_ratio"] = r["cantools_decode_us"] / r["fast_decode_us"]
        res["frames"][name] = r
    # round trip: host command (the SYNC) -> node (own thread, serving) -> its answer back
    cfg = BusConfig("virtual", "bench-can")
    host, node_bus = open_bus(cfg), open_bus(cfg)
    node = PiezoNode(load_model(), node_bus, 1e-4)
    enc = codec.fast_encoder("AmpCommand")
    dec = codec.fast_decoder("EncoderPosition")
    i_sync = codec.signal_names("EncoderPosition").index("SyncCounter")
    rtt = []
    node.start()
    for k in range(a.roundtrips):
        t0 = time.perf_counter()
        host.send(
            can.Message(
                arbitration_id=0x100,
                data=enc(VoltageSetpoint=1.0, OutputEnable=1, CyclePeriod=1e-4, Counter=k & 0xF),
                is_extended_id=False,
            )
        )
        while True:
            m = host.recv(1.0)
            if m is None:
                raise SystemExit("no answer from the node")
            if m.arbitration_id == 0x102 and dec(m.data)[i_sync] == k & 0xF:
                break
        rtt.append(time.perf_counter() - t0)
    node.stop()
    host.shutdown()
    node_bus.shutdown()
    rtt_us = np.array(rtt) * 1e6
    res["roundtrip_us"] = {"p50": float(np.percentile(rtt_us, 50)), "p99": float(np.percentile(rtt_us, 99))}
    worst_fast = max(max(r["fast_encode_us"], r["fast_decode_us"]) for r in res["frames"].values())
    worst_ratio = min(min(r["encode_ratio"], r["decode_ratio"]) for r in res["frames"].values())
    res["goals"] = {"fast_vs_cantools>=5": worst_ratio >= 5, "fast_us<2": worst_fast < 2}
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        for name, r in res["frames"].items():
            print(name, {k: round(v, 3) for k, v in r.items()})
        print("round trip", res["roundtrip_us"], "goals", res["goals"])
    return res


if __name__ == "__main__":
    main()

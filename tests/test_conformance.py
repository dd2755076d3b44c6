"""A node written only from dbc/README.md and the DBC (tests/conformance_node.py: cantools,
python-can and the CRC as the text spells it, nothing from ``hil``), in another process over
``udp_multicast``, driven by the loop: the contract is enough to build a node that works."""

from __future__ import annotations

import json
import os
import random
import re
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from hil import protocol as P
from hil import trajectories as T
from hil.bus import BusConfig
from hil.experiment import Experiment, run
from hil.model import load_model

pytest.importorskip("msgpack")

NODE = Path(__file__).with_name("conformance_node.py")
MODEL = load_model()


def test_the_conformance_node_uses_nothing_from_hil():
    src = NODE.read_text()
    assert not re.search(r"^\s*(import|from)\s+(hil|firmware_sim)\b", src, re.M)


@pytest.fixture(scope="module")
def node():
    rnd = random.Random(os.getpid() * 7919 + time.monotonic_ns())
    channel, port = f"239.75.{rnd.randrange(1, 255)}.{rnd.randrange(1, 255)}", rnd.randrange(20000, 60000)
    env = {
        **os.environ,
        "CAN_CONFIG": json.dumps({"interface": "udp_multicast", "port": port, "hop_limit": 0}),
    }
    proc = subprocess.Popen(
        # 0.5 s watchdog; alive for 600 s (ended at teardown): under xdist a test may wait its turn
        [sys.executable, str(NODE), str(P.REPO_DBC), "udp_multicast", channel, "600", "0.5"],
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = proc.stderr.readline()
    if "ready" not in line:
        proc.kill()  # never leave a node process behind a failed start
        proc.wait(5)
        raise AssertionError(f"the conformance node did not start: {line!r}")
    yield channel, port
    proc.terminate()
    proc.wait(5)
    proc.stderr.close()


def _status(channel, port) -> dict:
    b = can.Bus(interface="udp_multicast", channel=channel, port=port, hop_limit=0)
    try:
        end = time.monotonic() + 5
        while time.monotonic() < end:
            m = b.recv(0.5)
            if m is not None and m.arbitration_id == 0x101:
                return P.Codec().decode("AmpStatus", m.data)
        raise AssertionError("no AmpStatus from the conformance node")
    finally:
        b.shutdown()


@pytest.mark.parametrize("rate", [1000.0, 2000.0])
def test_loop_drives_a_node_written_from_the_contract(node, monkeypatch, tmp_path, rate):
    channel, port = node
    monkeypatch.setenv("CAN_CONFIG", json.dumps({"interface": "udp_multicast", "port": port, "hop_limit": 0}))
    exp = Experiment(
        MODEL,
        T.by_name("triangle", MODEL, 1.0),
        rate=rate,
        duration=1.0,
        bus=BusConfig("udp_multicast", channel),
        record=tmp_path / "conf.csv",
        stale_ticks=200,  # a loaded CI machine stalls the node process for ms at times
    )
    res = run(exp, raise_errors=False)
    s = res.stats
    assert res.error is None, res.error
    assert s.stop_reason == "completed" and s.ticks + s.missed == int(rate)
    assert s.stale_ticks <= 0.5 * s.ticks and s.rejected_total <= 0.5 * s.ticks, s
    assert s.rms_error_m < 1e-6  # the loop closes around a plant the feedforward does not know
    st = _status(channel, port)
    assert st["State"] != P.STATE_ENABLED and st["OutputVoltage"] == 0.0, st
    assert st["RejectedCount"] == 0, st  # no rejected first command, run after run


NODE_V3 = Path(__file__).with_name("conformance_node_v3.py")


def _node_v3(channel: str, env: dict, node_id: int, axis: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        [
            sys.executable,
            str(NODE_V3),
            str(P.REPO_DBC),
            "udp_multicast",
            channel,
            str(node_id),
            axis,
            "120",
            "0.5",
        ],
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = proc.stderr.readline()
    if "ready" not in line:
        proc.kill()
        proc.wait(5)
        raise AssertionError(f"the version-3 conformance node did not start: {line!r}")
    return proc


def test_the_version_3_conformance_node_uses_nothing_from_hil():
    src = NODE_V3.read_text()
    assert not re.search(r"^\s*(import|from)\s+(hil|firmware_sim)\b", src, re.M)


@pytest.mark.parametrize(("y_axis", "stops"), [("y", None), ("z", "NodeMismatch")])
def test_a_stage_drives_two_nodes_written_from_the_contract_by_their_ids(monkeypatch, y_axis, stops):
    """Two processes of the version-3 node written from dbc/README.md alone (node ids 0 and 1, one
    bus): one stage loop drives both by their ids to completion; a node that says it drives another
    axis than the stage's file has for its id is refused before anything is driven."""
    import numpy as np

    from hil.stage import Stage
    from hil.stage_run import StageRun, run_stage

    rnd = random.Random(os.getpid() * 104729 + time.monotonic_ns())
    channel, port = f"239.75.{rnd.randrange(1, 255)}.{rnd.randrange(1, 255)}", rnd.randrange(20000, 60000)
    cfg = json.dumps({"interface": "udp_multicast", "port": port, "hop_limit": 0})
    env = {**os.environ, "CAN_CONFIG": cfg}
    procs = [_node_v3(channel, env, 0, "x"), _node_v3(channel, env, 1, y_axis)]
    try:
        monkeypatch.setenv("CAN_CONFIG", cfg)
        stage = Stage({"x": MODEL, "y": MODEL}, {"x": 0, "y": 1}, np.zeros((2, 2)), "two nodes")
        tri = T.by_name("triangle", MODEL, 1.0)
        res = run_stage(
            StageRun(
                stage,
                {"x": tri, "y": tri},
                duration=1.0,
                bus=BusConfig("udp_multicast", channel),
                stale_ticks=200,
            ),
            raise_errors=False,
        )
    finally:
        for p in procs:
            p.terminate()
            p.wait(5)
            p.stderr.close()
    if stops is None:
        assert res.error is None, res.error
        assert res.stats.ticks + res.stats.missed == 1000 and set(res.stats.axes) == {"x", "y"}
        assert all(res.stats.axes[a]["stale_ticks"] < 200 for a in ("x", "y"))
    else:
        assert type(res.error).__name__ == stops and "drives axis z" in str(res.error), res.error
        assert res.stats.ticks == 0

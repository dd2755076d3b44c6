"""The loop against `hil sim` in another process, over python-can's `udp_multicast` interface.

Each test gets its own multicast group and UDP port (python-can's `CAN_CONFIG` environment
variable carries the port to both processes), so parallel runs on one machine never meet. The
bounds are generous: a loaded 2-core CI machine delays the node process by milliseconds at times;
what is checked is behaviour (completion, counted stale answers, the node's own status frame at
the end), never wall-clock figures.
"""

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
from hil.loop import NodeTooSlow, StaleEncoder
from hil.model import load_model

pytest.importorskip("msgpack")

MODEL = load_model()
CODEC = P.Codec()
STARTUP_S = 30.0  # the node process imports numpy, scipy, numba: seconds on a loaded machine


def _group() -> tuple[str, int]:
    rnd = random.Random(os.getpid() * 1000003 + time.monotonic_ns())
    return f"239.74.{rnd.randrange(1, 255)}.{rnd.randrange(1, 255)}", rnd.randrange(20000, 60000)


class Sim:
    """`hil sim` on a udp_multicast group of its own, in a subprocess."""

    def __init__(self, *args: str):
        self.channel, self.port = _group()
        self.env = {
            **os.environ,
            "CAN_CONFIG": json.dumps({"interface": "udp_multicast", "port": self.port, "hop_limit": 0}),
        }
        cmd = [sys.executable, "-c", "import sys; from hil.cli import main; sys.exit(main())"]
        # a watchdog of 0.5 s: this (virtual, 2-core) machine stalls a process for 50 ms at times,
        # which trips the contract's 50 ms; the tests check behaviour, tests/test_node.py the watchdog
        cmd += ["sim", "--interface", "udp_multicast", "--channel", self.channel, "--watchdog", "0.5", *args]
        self.proc = subprocess.Popen(cmd, env=self.env, stderr=subprocess.PIPE, text=True)
        self.banner = self.proc.stderr.readline()  # printed once the bus is open
        # the node's own bus line says its hop limit: 0, so no frame of the test leaves the machine
        if not all(w in self.banner for w in ("bus udp_multicast", "hop_limit=0", "watchdog 500 ms")):
            self.close()  # never leave a node process behind a failed start
            raise AssertionError(f"hil sim did not start: {self.banner!r}")

    def bus(self, **kw) -> can.BusABC:
        return can.Bus(interface="udp_multicast", channel=self.channel, port=self.port, hop_limit=0, **kw)

    def status(self) -> dict:
        """The node's next AmpStatus frame, decoded (the node's own word on its output)."""
        b = self.bus(can_filters=[{"can_id": 0x101, "can_mask": 0x7FF}])
        try:
            end = time.monotonic() + 5.0
            while time.monotonic() < end:
                m = b.recv(0.5)
                if m is not None and m.arbitration_id == 0x101 and CODEC.fast_decoder("AmpStatus")(m.data):
                    return CODEC.decode("AmpStatus", m.data)
            raise AssertionError("no AmpStatus from the node")
        finally:
            b.shutdown()

    def close(self) -> str:
        """Stop the node (SIGTERM); its closing line, what it says it saw."""
        self.proc.terminate()
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        rest = self.proc.stderr.read()
        self.proc.stderr.close()
        return rest


def _run(sim: Sim, monkeypatch, tmp_path, rate: float, seconds: float, **kw):
    monkeypatch.setenv(
        "CAN_CONFIG", json.dumps({"interface": "udp_multicast", "port": sim.port, "hop_limit": 0})
    )
    exp = Experiment(
        MODEL,
        T.by_name("triangle", MODEL, seconds),
        rate=rate,
        duration=seconds,
        bus=BusConfig("udp_multicast", sim.channel),
        record=tmp_path / f"x{rate:g}.csv",
        stale_ticks=kw.pop("stale_ticks", 200),  # a loaded CI machine stalls the node for ms
        **kw,
    )
    return run(exp, raise_errors=False)


@pytest.fixture(scope="module")
def sim():
    s = Sim()
    yield s
    s.close()


def _assert_stopped_safely(sim: Sim) -> None:
    st = sim.status()
    assert st["State"] != P.STATE_ENABLED and st["OutputVoltage"] == 0.0, st


@pytest.mark.parametrize("rate", [1000.0, 2000.0])
def test_loop_against_the_node_in_another_process(sim, monkeypatch, tmp_path, rate):
    n = int(rate * 1.0)
    res = _run(sim, monkeypatch, tmp_path, rate, 1.0, log=tmp_path / f"t{rate:g}.asc")
    s = res.stats
    assert res.error is None, res.error
    assert s.stop_reason == "completed" and s.ticks + s.missed == n
    assert s.stale_ticks <= 0.5 * s.ticks, s  # counted, and the loop still completes
    assert s.rms_error_m < 200e-9  # closed loop across processes tracks the triangle
    assert 0 < s.answer_p50_us < 1.25e6 / rate  # each sample answers the previous command
    assert s.node_min_period_s == pytest.approx(1 / 4000)  # hil sim's default, from its heartbeat
    # the own echo is never counted: about one command, one answer and the node's status and
    # heartbeat per tick (the echo would add one frame per tick)
    assert s.frames_per_s < (2.0 + 0.3) * rate
    _assert_stopped_safely(sim)
    # the log marks sent frames as sent and holds each command once
    frames = list(can.LogReader(str(tmp_path / f"t{rate:g}.asc")))
    sent = [m for m in frames if m.arbitration_id == 0x100]
    assert sent and all(not m.is_rx for m in sent)
    host = {0x100, CODEC.message("LoopStatus").frame_id}  # the commands, the loop's status
    assert all(not m.is_rx for m in frames if m.arbitration_id in host)
    assert all(m.is_rx for m in frames if m.arbitration_id not in host)
    # the frame rate the run reports is the log's over the run, both ways, LoopStatus included
    enabled = [m.timestamp for m in sent if CODEC.decode("AmpCommand", m.data)["OutputEnable"]]
    during = [m for m in frames if enabled[0] <= m.timestamp <= enabled[-1]]
    assert any(m.arbitration_id == CODEC.message("LoopStatus").frame_id for m in during)
    assert s.frames_per_s == pytest.approx(len(during) / (enabled[-1] - enabled[0]), rel=0.05)
    counters = [CODEC.decode("AmpCommand", m.data)["Counter"] for m in sent]
    assert all(b == (a + 1) % 16 for a, b in zip(counters, counters[1:], strict=False))  # each once
    # E2E initial state: every run restarts its counter at 0 and no command is rejected
    st = sim.status()
    assert st["RejectedCount"] == 0 and st["FaultCode"] == P.FAULT_NONE, st


def test_faults_injected_in_the_node_process_are_counted(monkeypatch, tmp_path):
    sim = Sim("--fault", "drop=0.02,corrupt=0.02,seed=5")
    try:
        res = _run(sim, monkeypatch, tmp_path, 1000.0, 1.0)
        s = res.stats
        assert res.error is None, res.error
        assert s.rejected.get("crc", 0) >= 3, s.rejected  # 2 % of ~1000 answers corrupted
        assert s.stale_ticks >= 10, s  # lost and corrupted answers hold the feedback
        _assert_stopped_safely(sim)
    finally:
        said = sim.close()
    # the node's own closing line: stopped by the signal, every tick's command applied (the
    # faults were in its answers) plus the handshake's, none rejected
    m = re.search(r"hil sim: stopped by SIGTERM: (\d+) commands applied, (\d+) rejected", said)
    assert m, said
    assert int(m.group(1)) >= s.ticks and int(m.group(2)) == 0, said


def test_silent_node_stops_the_loop_safely(monkeypatch, tmp_path):
    sim = Sim("--fault", "silent_at=0.5")
    try:
        res = _run(sim, monkeypatch, tmp_path, 1000.0, 2.0, stale_ticks=20)
        assert isinstance(res.error, StaleEncoder), res.error
        assert 0 < res.stats.ticks < 2000
    finally:
        sim.close()


def test_node_too_slow_for_the_loop_is_named_at_start_up(monkeypatch, tmp_path):
    sim = Sim("--rate", "500")
    try:
        res = _run(sim, monkeypatch, tmp_path, 1000.0, 0.5)
        assert isinstance(res.error, NodeTooSlow), res.error
        text = str(res.error)
        assert f"udp_multicast:{sim.channel}" in text and "2.000 ms" in text and "1000 Hz" in text
        assert res.stats.ticks == 0
    finally:
        sim.close()


def test_a_stage_of_two_axes_against_hil_sim_in_another_process(monkeypatch, tmp_path):
    """`hil sim --model xy_stage.toml` serves both nodes (ids 0 and 1) in another process; one
    `hil run` loop drives both over udp_multicast: it completes, each axis answered on its own
    identifiers, and at the end both nodes report their output disabled."""
    from pathlib import Path

    import hil
    from hil.stage import load_stage
    from hil.stage_run import StageRun, run_stage

    stage_file = Path(hil.__file__).parent / "data" / "xy_stage.toml"
    s = Sim("--model", str(stage_file))
    try:
        assert "a stage of 2 nodes (axis x node 0, axis y node 1)" in s.banner
        monkeypatch.setenv(
            "CAN_CONFIG", json.dumps({"interface": "udp_multicast", "port": s.port, "hop_limit": 0})
        )
        st = load_stage(stage_file)
        tri = T.by_name("triangle", st.axes["x"], 2.0)
        res = run_stage(
            StageRun(
                st,
                {"x": tri, "y": tri},
                duration=2.0,
                bus=BusConfig("udp_multicast", s.channel),
                stale_ticks=200,
            ),
            raise_errors=False,
        )
        assert res.error is None, res.error
        # real time on a loaded machine: a tick may be missed (skipped, counted), never sent late
        assert res.stats.ticks + res.stats.missed == 2000 and res.stats.ticks > 1500
        assert set(res.stats.axes) == {"x", "y"}
        for ax in ("x", "y"):
            assert res.stats.axes[ax]["stale_ticks"] < 200
            assert res.stats.axes[ax]["rms_error_m"] < 50e-9
    finally:
        said = s.close()
    assert re.search(
        r"axis x: \d+ commands applied, 0 rejected, axis y: \d+ commands applied, 0 rejected", said
    ), said


def test_ctrl_c_stops_the_simulated_stage_as_it_stops_one_node():
    """SIGINT to `hil sim --model STAGE.toml` said "error: stopped by SIGINT; nothing was driven",
    exit 1, after it had served a run; one node prints what it saw and exits 0."""
    import signal

    import hil

    stage = str(Path(hil.__file__).parent / "data" / "xy_stage.toml")
    sim = Sim("--model", stage)
    try:
        assert "a stage of 2 nodes" in sim.banner, sim.banner
        time.sleep(0.5)
        sim.proc.send_signal(signal.SIGINT)
        sim.proc.wait(10)
        rest = sim.proc.stderr.read()
    finally:
        if sim.proc.poll() is None:
            sim.close()
    assert sim.proc.returncode == 0, rest
    assert "axis x: 0 commands applied" in rest and "nothing was driven" not in rest, rest

"""Every way a run ends: signals (real processes), watchdogs, unexpected errors; overwrite guards;
the validation layer's limits."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from hil import trajectories as T
from hil import validate as V
from hil.bus import BusConfig
from hil.cli import main
from hil.errors import BadInput, ErrorBound, UnexpectedStop, Unstable
from hil.experiment import Experiment, run
from hil.files import atomic_write_text, check_outputs
from hil.formats import load_recording
from hil.model import load_model, model_from_dict
from hil.protocol import STATE_ENABLED, Codec

MODEL = load_model()
DEFAULT_TOML = Path(load_model().source).read_text()


def _errors(err: str) -> list[str]:
    """stderr without the line that names the bus (``hil run: bus ...``)."""
    return [x for x in err.strip().splitlines() if ": bus " not in x]


HIL = [sys.executable, "-c", "import sys; from hil.cli import main; sys.exit(main())"]


def _toml(tmp_path, name, old, new):
    assert old in DEFAULT_TOML
    p = tmp_path / name
    p.write_text(DEFAULT_TOML.replace(old, new))
    return p


def _last_command(log: Path) -> dict:
    codec = Codec()
    cmd = codec.message("AmpCommand").frame_id
    last = None
    with can.LogReader(str(log)) as reader:
        for msg in reader:
            if msg.arbitration_id == cmd:
                last = msg
    return codec.decode("AmpCommand", bytes(last.data))


def _spawn(tmp_path, name):
    rec, log = tmp_path / f"{name}.csv", tmp_path / f"{name}.log"
    args = ["run", "--duration", "600", "--record", str(rec), "--log", str(log), "--channel", name]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(HIL + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    return proc, rec, log


def _wait_rows(proc, rec, rows=200, timeout=60.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if rec.exists() and rec.read_text().count("\n") > rows:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    pytest.fail("the run never started")


@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGTERM, signal.SIGINT])
def test_signal_mid_run_drives_0v_and_tells_the_truth(tmp_path, sig):
    proc, rec, log = _spawn(tmp_path, f"sig{int(sig)}")
    _wait_rows(proc, rec)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    assert "Traceback" not in err and len(_errors(err)) == 1, err
    side = json.loads(rec.with_suffix(".json").read_text())
    assert side["finished"] is True
    assert side["statistics"]["stop_reason"] == f"interrupted: {sig.name}"
    assert side["rows"] == load_recording(rec).t.size > 200
    last = _last_command(log)  # the last frame on the bus: 0 V, output disabled
    assert last["VoltageSetpoint"] == 0.0 and last["OutputEnable"] == 0


def test_a_signal_inside_the_import_machinery_is_raised_once_out_of_it():
    """A SIGINT 0.3 s into ``hil run`` once landed in importlib's module-lock weakref callback: the
    ``Interrupted`` raised there was printed with a traceback ("Exception ignored in ... cb") and
    dropped. Delivering the signal again at once did not help (0.8 s in, the handler ran nested in
    the same callback). In an importlib frame the handler now sets the flag and an alarm, and the
    alarm raises it a moment later, where the exception propagates; its handler is restored."""
    from types import SimpleNamespace

    from hil.errors import Interrupted
    from hil.signals import STOP

    importing = SimpleNamespace(f_code=SimpleNamespace(co_filename="<frozen importlib._bootstrap>"))
    before = signal.getsignal(signal.SIGALRM)
    with STOP.installed():
        STOP(signal.SIGINT, importing)  # not raised in the import machinery
        assert STOP.requested
        with pytest.raises(Interrupted, match="SIGINT; nothing was driven"):
            time.sleep(2.0)  # the alarm's handler raises it here
        with pytest.raises(Interrupted):  # anywhere else at once
            STOP(signal.SIGINT, sys._getframe())
    assert signal.getsignal(signal.SIGALRM) == before


@pytest.mark.parametrize(
    "inner", ["/usr/lib/python3.11/functools.py", "/x/site-packages/llvmlite/binding/ffi.py"]
)
def test_a_signal_while_numba_compiles_is_raised_once_out_of_it(inner):
    """A SIGINT during start-up's compile of the kernels landed in llvmlite (a ctypes callback that
    swallowed it, then numba's "RuntimeError: no compiled object yet" ended the run; or a binding
    object's constructor, whose ``__del__`` printed a traceback at exit: CI, 2026-12-22). With
    numba or llvmlite anywhere on the stack the handler sets the flag and raises a moment later."""
    from types import SimpleNamespace

    from hil.errors import Interrupted
    from hil.signals import STOP

    def frame(path, back=None):
        return SimpleNamespace(f_code=SimpleNamespace(co_filename=path), f_back=back)

    compiling = frame(inner, frame("/x/site-packages/numba/core/compiler.py", frame("/x/hil/loop.py")))
    with STOP.installed():
        STOP(signal.SIGINT, compiling)  # not raised inside the compiler
        assert STOP.requested
        with pytest.raises(Interrupted, match="SIGINT; nothing was driven"):
            time.sleep(2.0)  # the alarm's handler raises it here, out of numba
        with pytest.raises(Interrupted):  # in our own code at once
            STOP(signal.SIGINT, frame("/x/hil/loop.py", frame("/x/hil/cli/run.py")))


@pytest.mark.parametrize("delay", [0.3, 0.8])
def test_sigint_during_start_up_is_one_line(tmp_path, delay):
    proc, rec, _ = _spawn(tmp_path, f"early{int(delay * 10)}")
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    assert "Traceback" not in err and len(_errors(err)) == 1, err
    assert "SIGINT" in err or "Ctrl-C" in err


def test_sigkill_leaves_a_readable_recording_that_says_unfinished(tmp_path):
    proc, rec, _ = _spawn(tmp_path, "kill")
    _wait_rows(proc, rec)
    proc.kill()
    proc.communicate(timeout=30)
    side = json.loads(rec.with_suffix(".json").read_text())
    assert side["finished"] is False and side["rows"] is None
    assert load_recording(rec).t.size > 200


# --------------------------------------------------------------------------- watchdogs, errors


def _exp(tmp_path, name, model=MODEL, duration=1.0, **kw):
    return Experiment(
        model,
        T.by_name("triangle", MODEL, duration),
        duration=duration,
        record=tmp_path / f"{name}.csv",
        bus=BusConfig("virtual", f"safety-{name}"),
        **kw,
    )


def _assert_stopped_safely(res, reason):
    assert res.node.v_out == 0.0 and res.node.state != STATE_ENABLED
    side = json.loads(res.record.with_suffix(".json").read_text())
    assert side["finished"] is True and side["statistics"]["stop_reason"].startswith(reason)
    assert side["rows"] == load_recording(res.record).t.size == res.stats.ticks


def test_unstable_loop_is_stopped(tmp_path):
    hot = load_model(_toml(tmp_path, "hot.toml", "beta = 5.0e9", "beta = 5.0e12"))
    res = run(_exp(tmp_path, "hot", hot, sim_model=MODEL), raise_errors=False)
    assert isinstance(res.error, Unstable)
    assert res.stats.ticks < 100  # stopped within a few tens of ticks, not after the whole run
    _assert_stopped_safely(res, "Unstable")


def test_rail_to_rail_reference_beyond_reach_is_not_unstable(tmp_path):
    far = T.Trajectory(np.arange(0, 1.001, 1e-3), 30e-6 * np.sin(2 * np.pi * 4 * np.arange(0, 1.001, 1e-3)))
    res = run(Experiment(MODEL, far, record=tmp_path / "far.csv", bus=BusConfig("virtual", "far")))
    assert res.stats.stop_reason == "completed" and res.stats.clipped > 100


def test_error_beyond_the_stroke_is_stopped(tmp_path, version_2_node):
    # the host reads the encoder 100x coarser than it is: the measured error is beyond any stroke
    wrong = load_model(_toml(tmp_path, "enc.toml", "signal_period = 0.5e-6", "signal_period = 50e-6"))
    res = run(_exp(tmp_path, "enc", wrong, sim_model=MODEL), raise_errors=False)
    assert isinstance(res.error, ErrorBound)
    _assert_stopped_safely(res, "ErrorBound")


def test_a_resonance_the_feedback_excites_is_called_unstable_not_an_encoder_fault(tmp_path):
    # an outside tester's run: a 45 Hz mode at damping 0.05 under the default beta rings rail to rail
    # every 11 ticks (too slow for the limit-cycle watch) and past the stroke; the error bound
    # stopped it, blaming the encoder
    p = tmp_path / "ringing.toml"
    p.write_text(DEFAULT_TOML + "\n[effects.dynamics]\nf_n = 45.0\nzeta = 0.05\ntau = 0.0\n")
    res = run(_exp(tmp_path, "ring", MODEL, duration=0.5, sim_model=load_model(p)), raise_errors=False)
    assert isinstance(res.error, Unstable), res.error
    assert "oscillation growing past the stroke" in str(res.error) and res.stats.clipped > 0
    _assert_stopped_safely(res, "Unstable")


def test_an_error_beyond_the_bound_is_an_oscillation_only_after_recent_swings():
    from hil.safety import Watchdog

    wd = Watchdog(1e-3, error_bound=1e-5)
    wd.clipped(10, 1)
    wd.clipped(30, -1)  # one swing: not yet an oscillation
    with pytest.raises(ErrorBound, match="the encoder or the loop is not working"):
        wd.error(40, 2e-5)
    wd.clipped(50, 1)  # two swings, 20 ticks apart
    with pytest.raises(Unstable, match="2 swings, each within 50 ms"):
        wd.error(60, 2e-5)
    with pytest.raises(ErrorBound):  # the last swing long ago: not this error's cause
        wd.error(200, 2e-5)
    wd.clipped(300, -1)  # a swing 250 ticks after the last starts a new series
    with pytest.raises(ErrorBound):
        wd.error(301, 2e-5)


class _Boom:
    def __init__(self):
        self.k = 0

    def step(self, y):
        self.k += 1
        if self.k == 50:
            raise ZeroDivisionError("not planned")
        return 0.0

    def describe(self):
        return {"kind": "boom"}


def test_unexpected_error_stops_safely_with_its_name(tmp_path):
    res = run(_exp(tmp_path, "boom", feedforward=_Boom()), raise_errors=False)
    assert isinstance(res.error, UnexpectedStop) and res.stats.ticks == 49
    _assert_stopped_safely(res, "UnexpectedStop: ZeroDivisionError: not planned")


# --------------------------------------------------------------------------- validation


def _doc(**amp):
    import tomllib

    doc = tomllib.loads(DEFAULT_TOML)
    doc["amplifier"].update(amp)
    return doc


def test_model_voltage_range_comes_from_the_dbc():
    lo, hi = V.voltage_range()
    assert (lo, hi) == (-250.0, 250.0)
    model_from_dict(_doc(v_max=hi))
    with pytest.raises(BadInput, match="AmpCommand frame carries"):
        model_from_dict(_doc(v_max=hi + 0.5))
    with pytest.raises(BadInput, match="AmpCommand frame carries"):
        model_from_dict(_doc(v_min=lo - 1))


def test_realtime_rate_limit_follows_the_bit_rate():
    full, slow = V.max_realtime_rate(1_000_000), V.max_realtime_rate(125_000)
    # periodic frames: status 100/s, heartbeat and NodeInfo 10/s each, the host's LoopStatus
    # 100/s (real time)
    assert 3000 < full < 4300 and slow == pytest.approx((125_000 / 135 - 220) / 2)
    assert V.check_run(1000, 1.0, realtime=True) == 1000
    with pytest.raises(BadInput, match="more than the bus carries"):
        V.check_run(1000, 1.0, realtime=True, bitrate=125_000)
    V.check_run(5000, 0.1, realtime=False)  # lock-step holds any rate up to the limit


@pytest.mark.parametrize(
    "argv, text",
    [
        (["sim", "--rate", "-10"], "--rate"),
        (["sim", "--rate", "0"], "--rate"),
        (["sim", "--watchdog", "0"], "--watchdog"),
        (["sim", "--watchdog", "nan"], "--watchdog"),
        (["sim", "--rate", "1e9"], "--rate"),
        (["sim", "--duration", "nan"], "--duration"),
        (["run", "--rate", "-100"], "--rate"),
        (["run", "--realtime", "--rate", "5000"], "bus carries"),
        (["run", "--duration", "0"], "--duration"),
        (["run", "--duration", "-5"], "--duration"),
        (["run", "--duration", "1e-5"], "0 ticks at 1000 Hz: a run needs at least two"),
        (["run", "--bitrate", "-5"], "--bitrate"),
        (["run", "--fault", "drop=nan"], "fault drop"),
        (["run", "--fault", "silent_at=-1"], "fault silent_at"),
        (["run", "--interface", "nosuchbus"], "nosuchbus"),
        (["demo", "--seconds", "-1"], "--seconds"),
        (["tune", "hysteresis", "--n", "0"], "--n"),
        (["tune", "hysteresis", "--step", "0"], "--step"),
        (["tune", "hysteresis", "--step", "1.5"], "--step"),
        (["tune", "hysteresis", "--hold", "0"], "--hold"),
        (["tune", "spring", "--amplitude", "0"], "--amplitude"),
        (["tune", "hysteresis", "--demag", "-3"], "--demag"),
        (["tune", "hysteresis", "--start", "1e-8,nan"], "--start"),
    ],
)
def test_absurd_values_are_one_line_errors(tmp_path, capsys, argv, text):
    argv = argv + (["--record", str(tmp_path / "r.csv")] if argv[0] == "run" else [])
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert text in err and len(err.splitlines()) == 1, err


def test_model_rate_beyond_the_clock_is_refused(tmp_path, capsys):
    fast = _toml(tmp_path, "fast.toml", "rate = 1000.0", "rate = 1e9")
    assert main(["run", "--model", str(fast), "--record", str(tmp_path / "r.csv")]) == 2
    assert "[controller]" in capsys.readouterr().err


# --------------------------------------------------------------------------- outputs


def test_outputs_never_overwrite_inputs_or_each_other(tmp_path, capsys):
    rec = tmp_path / "run.csv"
    args = ["run", "--duration", "0.05", "--channel", "guard", "--record", str(rec)]
    assert main(args) == 0
    before = rec.read_bytes()
    assert main(args) == 2 and "--force" in capsys.readouterr().err
    assert rec.read_bytes() == before  # the first recording is kept
    assert main([*args, "--log", str(rec.with_suffix(".log")), "--force"]) == 0
    log = tmp_path / "same.log"
    assert main([*args[:-1], str(log), "--log", str(log), "--force"]) == 2
    assert "two outputs" in capsys.readouterr().err
    assert main(["convert", str(rec), str(rec), "--format", "dbo"]) == 2
    assert "refusing to overwrite an input" in capsys.readouterr().err
    assert main(["run", "--duration", "0.05", "--record", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
    (tmp_path / "file").write_text("x")
    assert main(["demo", "--out", str(tmp_path / "file")]) == 2
    assert "is a file" in capsys.readouterr().err


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path):
    p = tmp_path / "model.toml"
    atomic_write_text(p, "old")
    with pytest.raises(ZeroDivisionError):
        from hil.files import atomic_path

        with atomic_path(p) as tmp:
            tmp.write_text("half")
            raise ZeroDivisionError
    assert p.read_text() == "old" and sorted(x.name for x in tmp_path.iterdir()) == ["model.toml"]
    with pytest.raises(BadInput, match="exists"):
        check_outputs({"--out": p})
    check_outputs({"--out": p}, force=True)


def test_atomic_write_keeps_the_file_mode(tmp_path):
    """A rewritten file keeps its permission bits; a new one gets what the umask gives (mkstemp's
    temporary file is 0600)."""
    import os
    import stat

    old = os.umask(0o022)
    try:
        fresh = atomic_write_text(tmp_path / "new.toml", "x")
        assert stat.S_IMODE(fresh.stat().st_mode) == 0o644
        kept = tmp_path / "kept.toml"
        kept.write_text("old")
        kept.chmod(0o640)
        atomic_write_text(kept, "new")
        assert stat.S_IMODE(kept.stat().st_mode) == 0o640 and kept.read_text() == "new"
    finally:
        os.umask(old)


def test_square_wave_beyond_reach_clipped_at_each_rail_in_turn_is_not_unstable():
    from hil.safety import Watchdog

    # beyond reach, so the run's share of ticks at the limits is off (``safety.rail_share``)
    wd = Watchdog(1e-3, rail_share=None)  # unstable: 20 swings in a row, each within 5 ticks of the last
    for k in range(2000):  # held at one limit for 50 ticks, then at the other: 39 swings, 50 apart
        wd.clipped(k, 1 if (k // 50) % 2 == 0 else -1)
    with pytest.raises(Unstable):  # a limit cycle at the rails after it is still stopped
        for k in range(2000, 2100):
            wd.clipped(k, 1 if k % 4 < 2 else -1)


def test_can_log_is_closed_when_closing_the_recording_fails(tmp_path, monkeypatch):
    from hil.recording import RecordingWriter

    def full(self, **extra):
        raise OSError(28, "No space left on device", str(self.path))

    monkeypatch.setattr(RecordingWriter, "close", full)
    log = tmp_path / "full.log"
    with pytest.raises(OSError):
        run(_exp(tmp_path, "full", duration=0.2, log=log))
    last = _last_command(log)  # the log has every frame up to the stop: 0 V, disabled
    assert last["VoltageSetpoint"] == 0.0 and last["OutputEnable"] == 0


def test_a_signal_during_the_last_wait_is_not_reported_completed(tmp_path, monkeypatch):
    """SIGTERM arriving while the loop waits for the tick past the end: the run says it was
    interrupted (exit 1 at the CLI), not completed; the output still ends at 0 V."""
    import hil.experiment as E
    from hil.clocks import LockStepClock
    from hil.errors import Interrupted

    n = 50

    class LastWaitSignalled(LockStepClock):
        def wait(self) -> int:
            k = super().wait()
            if k == n:  # the wait that would end the run
                os.kill(os.getpid(), signal.SIGTERM)
            return k

    monkeypatch.setattr(E, "LockStepClock", LastWaitSignalled)
    exp = Experiment(
        MODEL, T.by_name("triangle", MODEL, n / 1000), rate=1000.0, bus=BusConfig("virtual", "last-wait")
    )
    res = run(exp, raise_errors=False)
    assert isinstance(res.error, Interrupted), res.error
    assert res.stats.stop_reason == "interrupted: SIGTERM" and res.stats.ticks == n
    assert res.node.v_out == 0.0 and res.node.state != STATE_ENABLED


def test_a_failure_before_tick_0_leaves_the_garbage_collector_as_it_was(monkeypatch):
    import gc

    import hil.experiment as E
    from hil.clocks import LockStepClock

    class FailsAtTheStart(LockStepClock):
        starts = 0

        def start(self) -> None:
            FailsAtTheStart.starts += 1
            if FailsAtTheStart.starts == 2:  # the handshake's start passed, the run's fails
                raise OSError("clock refused")
            super().start()

    monkeypatch.setattr(E, "LockStepClock", FailsAtTheStart)
    assert gc.isenabled()
    frozen = gc.get_freeze_count()
    exp = Experiment(MODEL, T.by_name("triangle", MODEL, 0.05), rate=1000.0, bus=BusConfig("virtual", "gc-0"))
    res = run(exp, raise_errors=False)
    assert isinstance(res.error, UnexpectedStop) and "clock refused" in str(res.error)
    assert gc.isenabled() and gc.get_freeze_count() == frozen


@pytest.mark.parametrize("realtime", [False, True])
def test_the_full_garbage_collection_before_tick_0_only_with_deadlines(monkeypatch, realtime):
    """A real-time loop collects the garbage before its first tick (no collector pause in a tick);
    a lock-step run skips that long collection, and both leave the collector as they found it."""
    import gc

    full = []
    collect = gc.collect
    monkeypatch.setattr(gc, "collect", lambda *a: full.append(a) or collect(*a))
    frozen = gc.get_freeze_count()
    traj = T.by_name("triangle", MODEL, 0.05)
    bus = BusConfig("virtual", f"gc-deadlines-{realtime}")
    res = run(Experiment(MODEL, traj, rate=1000.0, bus=bus, realtime=realtime), raise_errors=False)
    assert res.error is None and res.stats.ticks > 0, res.error  # real time may miss ticks under load
    assert (len(full) >= 1) == realtime, full
    assert gc.isenabled() and gc.get_freeze_count() == frozen


class _FullAfter:
    """A file on a disk that fills after ``n`` writes: every write then fails as a full disk's
    does (``[Errno 28]``, no file named), and so do writes to any other file (``full``). A full
    disk cannot be made here without mounting one; this is its behaviour as the OS shows it."""

    def __init__(self, f, n, full):
        self.f, self.n, self.full = f, n, full

    def write(self, text):
        if self.n <= 0:
            self.full.append(True)
            raise OSError(28, "No space left on device")
        self.n -= 1
        return self.f.write(text)

    def __getattr__(self, name):
        return getattr(self.f, name)


def test_a_disk_that_fills_mid_run_stops_it_naming_the_recording(tmp_path, monkeypatch):
    """The CSV fills the disk at row 300: the run stops as ``RecordingFailed`` naming the CSV (not
    the sidecar, which cannot be rewritten either and was named instead), at 0 V and disabled;
    the rows before stay readable and the sidecar written at the start says finished: false."""
    import hil.files
    from hil.errors import RecordingFailed
    from hil.recording import RecordingWriter

    full: list[bool] = []
    real_init, real_atomic = RecordingWriter.__init__, hil.files.atomic_write_text

    def init(self, *a, **kw):
        real_init(self, *a, **kw)
        self._f = _FullAfter(self._f, 300, full)

    def atomic(path, text, *a, **kw):
        if full:
            raise OSError(28, "No space left on device", str(path) + ".tmp")
        return real_atomic(path, text, *a, **kw)

    monkeypatch.setattr(RecordingWriter, "__init__", init)
    monkeypatch.setattr(hil.files, "atomic_write_text", atomic)
    log = tmp_path / "full.log"
    res = run(_exp(tmp_path, "fills", duration=1.0, log=log), raise_errors=False)
    rec = tmp_path / "fills.csv"
    assert isinstance(res.error, RecordingFailed), res.error
    assert str(rec) in str(res.error) and "No space left on device" in str(res.error)
    assert res.stats.stop_reason.startswith("RecordingFailed") and str(rec) in res.stats.stop_reason
    assert res.node.v_out == 0.0 and res.node.state != STATE_ENABLED
    last = _last_command(log)
    assert last["VoltageSetpoint"] == 0.0 and last["OutputEnable"] == 0
    side = json.loads(rec.with_suffix(".json").read_text())
    assert side["finished"] is False and side["rows"] is None
    assert load_recording(rec).t.size == 300


def test_a_can_log_that_fills_the_disk_stops_the_run_naming_the_log(tmp_path, monkeypatch):
    """python-can's writers raise a full disk's error without a file name: the run stops as
    ``RecordingFailed`` naming the log, at 0 V and disabled, and the recording is finished."""
    from hil.canlog import CanLog
    from hil.errors import RecordingFailed

    real_init = CanLog.__init__
    full: list[bool] = []

    def init(self, *a, **kw):
        real_init(self, *a, **kw)
        logger = self.logger
        writes = {"n": 200}

        def on_message_received(msg):
            if writes["n"] <= 0:
                full.append(True)
                raise OSError(28, "No space left on device")
            writes["n"] -= 1
            type(logger).on_message_received(logger, msg)

        logger.on_message_received = on_message_received

    monkeypatch.setattr(CanLog, "__init__", init)
    log = tmp_path / "filled.asc"
    res = run(_exp(tmp_path, "logfills", duration=1.0, log=log), raise_errors=False)
    assert isinstance(res.error, RecordingFailed), res.error
    assert str(log) in str(res.error) and full
    assert res.node.v_out == 0.0 and res.node.state != STATE_ENABLED
    side = json.loads((tmp_path / "logfills.json").read_text())
    assert side["finished"] is True and side["statistics"]["stop_reason"].startswith("RecordingFailed")
    assert side["rows"] == load_recording(tmp_path / "logfills.csv").t.size == res.stats.ticks

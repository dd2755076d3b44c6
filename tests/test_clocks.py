"""The real-time clock's spin adapts to the sleep overshoot it sees; the kernel's timer slack; the
real-time priority (SCHED_FIFO) of the waiting thread, and its refusal."""

import os
import resource
import sys
from pathlib import Path

import pytest

import hil
from hil.clocks import LockStepClock, RealTimeClock, check_rt_priority, precise_sleep
from hil.errors import BadInput


def test_spin_follows_the_98th_percentile_of_the_overshoot_within_bounds():
    c = RealTimeClock(1e-3)
    assert c.spin == pytest.approx(2e-4)  # starts at the bound: 0.2 of the period
    for i in range(256):
        c._adapt(30e-6 if i % 100 else 90e-6)  # mostly 30 us, a few 90 us
    assert c.spin == pytest.approx(40e-6)  # 30 us (the 98th percentile) + 10 us
    for _ in range(256):
        c._adapt(5e-3)  # a loaded machine: never more than the bound
    assert c.spin == pytest.approx(2e-4)
    fixed = RealTimeClock(1e-3, spin=7e-4)
    fixed._adapt(1e-6)
    assert fixed.spin == 7e-4 and not fixed.adaptive


def test_answer_wait_only_where_the_node_answers_elsewhere():
    assert RealTimeClock(1e-3).answer_wait == pytest.approx(2.5e-4)
    assert RealTimeClock(1e-3, on_tick=lambda: None).answer_wait == 0.0
    assert LockStepClock(1e-3, lambda: None).answer_wait == 0.0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl is Linux only")
def test_timer_slack_is_set_on_linux():
    assert precise_sleep() is True
    c = RealTimeClock(1e-3)
    c.start()
    assert c.precise


def _fifo_permitted() -> bool:
    try:
        check_rt_priority(1)
    except BadInput:
        return False
    return True


needs_fifo = pytest.mark.skipif(
    not sys.platform.startswith("linux") or not _fifo_permitted(), reason="no SCHED_FIFO here"
)


@needs_fifo
def test_rt_priority_runs_the_waiting_thread_fifo_and_restores_it():
    before = os.sched_getscheduler(0)
    c = RealTimeClock(1e-3, priority=7)
    c.start()
    assert os.sched_getscheduler(0) == os.SCHED_FIFO and os.sched_getparam(0).sched_priority == 7
    c.wait()
    c.start()  # the handshake and the run both start the clock: one priority change, one undo
    c.stop()
    assert os.sched_getscheduler(0) == before
    c.stop()  # a second stop changes nothing
    assert os.sched_getscheduler(0) == before


@needs_fifo
def test_a_run_with_rt_priority_says_so_and_leaves_the_thread_as_it_was(tmp_path):
    from hil import trajectories
    from hil.bus import BusConfig
    from hil.experiment import Experiment, run
    from hil.model import load_model

    model = load_model()
    before = os.sched_getscheduler(0)
    exp = Experiment(
        model,
        trajectories.by_name("triangle", model, 0.05),
        rate=1000.0,
        realtime=True,
        bus=BusConfig("virtual", "rt-prio"),
        rt_priority=5,
    )
    res = run(exp)
    assert res.stats.stop_reason == "completed" and res.stats.rt_priority == 5
    assert os.sched_getscheduler(0) == before


@pytest.mark.skipif(not hasattr(os, "fork") or os.geteuid() != 0, reason="needs root to drop to nobody")
def test_rt_priority_refused_without_permission_names_the_reason():
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: an ordinary user with no real-time limit
        try:
            os.setgid(65534)
            os.setuid(65534)
            resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
            check_rt_priority(50)
            os.write(w, b"accepted")
        except BadInput as exc:
            os.write(w, str(exc).encode())
        finally:
            os._exit(0)
    os.close(w)
    os.waitpid(pid, 0)
    with os.fdopen(r) as f:
        text = f.read()
    assert text.startswith("--rt-priority 50: the kernel refused SCHED_FIFO: not permitted"), text
    assert "\n" not in text


def test_rt_priority_out_of_range_is_refused(capsys):
    with pytest.raises(BadInput, match="1..99"):
        check_rt_priority(100)
    from hil.cli import main

    assert main(["sim", "--rt-priority", "0"]) == 2
    assert "--rt-priority: must be >= 1" in capsys.readouterr().err


@needs_fifo
def test_a_stage_run_takes_its_rt_priority_too():
    """A stage's loop ran as an ordinary task whatever --rt-priority said."""
    from hil import trajectories
    from hil.bus import BusConfig
    from hil.stage import load_stage
    from hil.stage_run import StageRun, run_stage

    stage = load_stage(Path(hil.__file__).parent / "data" / "xy_stage.toml")
    trajs = {a: trajectories.by_name("triangle", stage.axes[a], 0.05) for a in stage.names}
    before = os.sched_getscheduler(0)
    sr = StageRun(
        stage, trajs, duration=0.05, realtime=True, bus=BusConfig("virtual", "rt-stage"), rt_priority=6
    )
    res = run_stage(sr)
    assert res.stats.stop_reason == "completed" and res.stats.rt_priority == 6
    assert os.sched_getscheduler(0) == before


def test_a_stage_refuses_an_rt_priority_out_of_range_before_its_bus_opens(capsys):
    from hil.cli import main

    stage = str(Path(hil.__file__).parent / "data" / "xy_stage.toml")
    for argv in (
        ["run", "--model", stage, "--rt-priority", "100"],
        ["sim", "--model", stage, "--rt-priority", "100"],
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert "--rt-priority" in err and ("1..99" in err or "<= 99" in err), err

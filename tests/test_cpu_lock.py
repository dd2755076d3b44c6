"""The lock that keeps a test with deadlines alone under pytest-xdist (``tests/conftest.py``)."""

import threading
from pathlib import Path

from conftest import PARALLEL_SAFE, _cpu_lock


def _holder(run: Path, shared: bool, entered: threading.Event, leave: threading.Event) -> threading.Thread:
    def hold():
        with _cpu_lock(run, shared):
            entered.set()
            leave.wait(30)

    t = threading.Thread(target=hold, daemon=True)
    t.start()
    return t


def test_shared_holders_meet_and_an_exclusive_one_waits_for_them_and_keeps_new_ones_out(tmp_path):
    run = tmp_path
    a_in, a_out, b_in, b_out, x_in, x_out, c_in, c_out = (threading.Event() for _ in range(8))
    a = _holder(run, True, a_in, a_out)
    assert a_in.wait(10)
    b = _holder(run, True, b_in, b_out)
    assert b_in.wait(10)  # two parallel-safe tests side by side
    x = _holder(run, False, x_in, x_out)
    assert not x_in.wait(0.5)  # the exclusive one waits for both ...
    c = _holder(run, True, c_in, c_out)
    assert not c_in.wait(0.5)  # ... and while it waits no new shared one starts
    a_out.set()
    a.join(10)
    assert not x_in.wait(0.3)
    b_out.set()
    b.join(10)
    assert x_in.wait(10) and not c_in.is_set()  # alone now
    assert not c_in.wait(0.3)
    x_out.set()
    x.join(10)
    assert c_in.wait(10)
    c_out.set()
    c.join(10)


def test_the_tests_with_deadlines_are_not_declared_parallel_safe():
    for module in ("test_loop", "test_safety", "test_cross_process", "test_conformance", "test_clocks"):
        assert module not in PARALLEL_SAFE

"""The real-time clock's spin adapts to the sleep overshoot it sees; the kernel's timer slack."""

import sys

import pytest

from hil.clocks import LockStepClock, RealTimeClock, precise_sleep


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

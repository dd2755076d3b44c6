import os
from pathlib import Path

import pytest
from can.interfaces import virtual
from hypothesis import settings

# CI draws the same examples every run (a green main stays green); HYPOTHESIS_PROFILE=dev explores
# new ones at random, more of them
settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True, database=None)
settings.register_profile("dev", max_examples=200, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def pytest_collection_modifyitems(config, items):
    if os.environ.get("PIEZO_HIL_INTERFACE"):
        return
    skip = pytest.mark.skip(
        reason="needs a real CAN interface: set PIEZO_HIL_INTERFACE (and PIEZO_HIL_CHANNEL)"
    )
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)


REAL_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


@pytest.fixture
def real_data() -> Path:
    """``../shared/data/real`` beside the repository (the measurements are never copied in)."""
    if not REAL_DATA.is_dir():
        pytest.skip(f"real data not found at {REAL_DATA}")
    return REAL_DATA


@pytest.fixture(autouse=True)
def every_bus_shut_down():
    """Fail a test that leaves a python-can virtual bus open (python-can's own test suite does
    this): every bus a test opens, directly or through an experiment, must be shut down."""
    yield
    with virtual.channels_lock:
        leaked = {ch: len(q) for ch, q in virtual.channels.items() if q}
        virtual.channels.clear()  # the next test starts clean either way
    assert not leaked, f"virtual CAN buses left open (channel: count): {leaked}"

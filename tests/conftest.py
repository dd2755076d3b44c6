import fcntl
import os
from contextlib import contextmanager
from pathlib import Path

if os.environ.get("PYTEST_XDIST_WORKER"):
    # one BLAS thread per worker (set before numpy loads): two workers of two threads each on two
    # cores only contend
    for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")

import socket

import can
import pytest
from can.interfaces import virtual
from can.interfaces.udp_multicast import bus as udp_multicast
from hypothesis import settings

# CI draws the same examples every run (a green main stays green); HYPOTHESIS_PROFILE=dev explores
# new ones at random, more of them
settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True, database=None)
settings.register_profile("dev", max_examples=200, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


# the modules whose tests only compute (numerics, lock-step loops on the in-process virtual bus): with
# pytest-xdist (``-n 2``, the README's test command) they run beside one another. Every other test
# (real-time ticks, udp_multicast, other processes, signals) runs alone: it holds the CPU lock
# below exclusively, so no other worker's test takes the cores its deadlines need. They run in this
# order, after all the tests that run alone: the longest first, the quick ones fill the end
PARALLEL_SAFE = (
    "test_diagnose",
    "test_tuning",
    "test_start_state",
    "test_hysteresis",
    "test_model",
    "test_protocol",
    "test_physics_truth",
)


def _rank(item) -> int:
    """0 for a test that runs alone, else 1 + its module's place in ``PARALLEL_SAFE``."""
    module = item.module.__name__.rpartition(".")[2]
    return PARALLEL_SAFE.index(module) + 1 if module in PARALLEL_SAFE else 0


def pytest_configure(config):
    # the scheduler keeps two tests queued per worker (xdist's default, a quarter of what is left, would
    # hold a worker's tests that run alone behind the other worker's long parallel-safe ones)
    if hasattr(config.option, "maxschedchunk") and config.option.maxschedchunk is None:
        config.option.maxschedchunk = 1


def pytest_collection_modifyitems(config, items):
    # the tests that run alone first, those that share the CPU after (a stable sort, the same on
    # every worker): the workers then take turns through the first and run the rest side by side
    items.sort(key=_rank)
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


_CAN_VARIABLES = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG")


@pytest.fixture(autouse=True, scope="session")
def no_python_can_config_of_the_user():
    """The suite does not depend on the user's python-can configuration (``~/.canrc``, ``CAN_*``
    variables): in this process none is read, from the first fixture on. A test about that
    configuration writes its own (``tests/test_bus.py``'s ``no_user_config``); subprocesses get the
    environment without the variables, and every bus they open is named on their command line."""
    with pytest.MonkeyPatch.context() as mp:
        for var in [v for v in os.environ if v.startswith(_CAN_VARIABLES)]:
            mp.delenv(var)
        mp.setattr(can, "rc", {})
        mp.setattr(can.util, "CONFIG_FILES", [])
        yield


def multicast_hops(sock: socket.socket) -> int:
    """The hop limit (IPv4 TTL, IPv6 hops) of a UDP socket's multicast datagrams."""
    if sock.family == socket.AF_INET6:
        return sock.getsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS)
    return sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL)


_UDP_SOCKETS: list[tuple[str, int]] = []  # (group:port, hop limit) of each socket not yet checked


@pytest.fixture(autouse=True, scope="session")
def every_udp_multicast_socket_is_seen():
    """Every udp_multicast socket this process opens (the package's, a test's, python-can's own) is
    noted with its hop limit as it is made, fixtures of any scope included."""
    create = udp_multicast.GeneralPurposeUdpMulticastBus._create_socket

    def noted(self, address_family):
        sock = create(self, address_family)
        _UDP_SOCKETS.append((f"{self.group}:{self.port}", multicast_hops(sock)))
        return sock

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(udp_multicast.GeneralPurposeUdpMulticastBus, "_create_socket", noted)
        yield


@pytest.fixture(autouse=True)
def udp_multicast_stays_on_this_machine(every_udp_multicast_socket_is_seen):
    """Fail a test after which a udp_multicast socket (opened by it, or by a fixture it used) has
    a hop limit above 0: with python-can's default of 1 every frame is sent onto the local network,
    not only to this machine's processes. Yields a function that lists the sockets the test opened
    so far."""
    before = len(_UDP_SOCKETS)
    yield lambda: _UDP_SOCKETS[before:]
    seen = list(_UDP_SOCKETS)
    _UDP_SOCKETS.clear()
    beyond = [(where, hops) for where, hops in seen if hops > 0]
    assert not beyond, f"udp_multicast sockets that would transmit beyond this machine: {beyond}"


@contextmanager
def _cpu_lock(folder: Path, shared: bool):
    """A readers-writer lock across the processes that share ``folder``: shared for a parallel-safe
    test, exclusive otherwise. A turnstile gives the exclusive one priority: while it waits, no new
    shared test starts."""
    with open(folder / "cpu.turnstile", "a") as gate, open(folder / "cpu.lock", "a") as cpu:
        fcntl.flock(gate, fcntl.LOCK_EX)
        try:
            fcntl.flock(cpu, fcntl.LOCK_SH if shared else fcntl.LOCK_EX)
        finally:
            fcntl.flock(gate, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(cpu, fcntl.LOCK_UN)


@pytest.fixture(autouse=True)
def cpu_alone_unless_parallel_safe(request, tmp_path_factory):
    """Under pytest-xdist, a test outside ``PARALLEL_SAFE`` runs with no other test beside it. The
    lock lives in the run's base temporary folder (each worker's is inside it; pytest cleans it up)."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        yield
        return
    with _cpu_lock(tmp_path_factory.getbasetemp().parent, _rank(request.node) > 0):
        yield


@pytest.fixture
def version_2_node(monkeypatch):
    """The simulated node speaks protocol version 2 (no NodeInfo): what the host knows of its
    encoder is the model file alone, so the run-time checks (``EncoderScale``, ``ErrorBound``) are
    what find a wrong one; a version-3 node is refused before driving (``NodeMismatch``)."""
    import firmware_sim.node as node_mod

    init = node_mod.PiezoNode.__init__

    def version_2(self, *a, **k):
        init(self, *a, **{**k, "version": 2})

    monkeypatch.setattr(node_mod.PiezoNode, "__init__", version_2)

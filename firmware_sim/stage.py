"""A simulated stage of several axes: one ``PiezoNode`` per axis, each with its node id and bus,
the axes' voltages coupled (``hil.stage``: axis i's actuator sees ``v_i + sum_j C_ij v_j``).

Each node keeps the whole contract on its own identifiers; the coupling is the only thing they
share (each reads the others' present amplifier output when it steps its physics)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence

import can
import numpy as np

from firmware_sim.faults import FaultConfig
from firmware_sim.node import PiezoNode
from hil import protocol as P
from hil.stage import Stage

LOG = logging.getLogger(__name__)


class StageSim:
    """The nodes of ``stage`` on ``buses`` (one bus object per node, in the axes' order)."""

    def __init__(
        self,
        stage: Stage,
        buses: Sequence[can.BusABC],
        dt: float = 1e-3,
        *,
        codec: P.Codec | None = None,
        faults: dict[str, FaultConfig] | None = None,
        seed: int = 0,
        min_period: float = 1e-4,
        watchdog: float = 0.05,
        version: int | None = None,
        pump: Callable[[], None] | None = None,
        bus: can.BusABC | None = None,
    ) -> None:
        if len(buses) != len(stage.axes):
            raise ValueError(f"{len(stage.axes)} axes need {len(stage.axes)} buses, got {len(buses)}")
        codec = codec or P.Codec()
        self.stage = stage
        self.pump = pump  # the nodes' shared bus read once a step (``hil.bus.Demux``), if shared
        self.bus = bus  # the bus every node's frames go over, when one is shared (``serve``)
        self.bus_errors = 0
        self.nodes: list[PiezoNode] = []
        c = np.asarray(stage.coupling, float)
        for i, (name, model) in enumerate(stage.axes.items()):
            row = c[i]
            coupling = self._coupling(i, row) if np.any(row) else None
            self.nodes.append(
                PiezoNode(
                    model,
                    buses[i],
                    dt,
                    codec=codec,
                    faults=(faults or {}).get(name),
                    seed=seed + i,
                    min_period=min_period,
                    watchdog=watchdog,
                    version=version,
                    node_id=stage.node_ids[name],
                    axis=name,
                    coupling=coupling,
                )
            )

    def _coupling(self, i: int, row: np.ndarray) -> Callable[[PiezoNode], float]:
        others = [(j, float(g)) for j, g in enumerate(row) if j != i and g]

        def voltage(node: PiezoNode) -> float:
            return node.v_out + sum(g * self.nodes[j].v_out for j, g in others)

        return voltage

    def step(self) -> None:
        """Lock-step: every node once."""
        if self.pump is not None:
            self.pump()
        for node in self.nodes:
            node.step()

    @property
    def wall0(self) -> float:
        return self.nodes[0].wall0

    @property
    def now(self) -> float:
        return self.nodes[0].now

    def serve(self, stop: threading.Event, duration: float | None = None) -> None:
        """On the wall clock until ``stop`` (or ``duration``): nodes on one shared bus (``bus``
        given) are served by one thread that reads it once and hands each command to its node
        (no thread per node fighting for the interpreter, no frame parsed once per node); nodes on
        buses of their own each in a thread."""
        if self.bus is not None:
            self._serve_shared(stop, duration)
            return
        threads = [threading.Thread(target=n.serve, args=(stop, duration), daemon=True) for n in self.nodes]
        for th in threads:
            th.start()
        try:
            for th in threads:
                while th.is_alive():
                    th.join(0.1)
        finally:
            stop.set()
            for th in threads:
                th.join(2)

    def _serve_shared(self, stop: threading.Event, duration: float | None) -> None:
        bus = self.bus
        assert bus is not None
        by_cmd = {n.codec.message("AmpCommand").frame_id: n for n in self.nodes}
        perf = time.perf_counter
        t0 = perf()
        wall0 = time.time()
        for n in self.nodes:
            n.wall0 = wall0
        while not stop.is_set():
            now = perf() - t0
            if duration is not None and now >= duration:
                return
            for n in self.nodes:
                n.now = now
            due = min(n.next_due() for n in self.nodes)
            try:
                msg = bus.recv(max(0.0, due - now))
                while msg is not None:
                    node = by_cmd.get(msg.arbitration_id)
                    if node is not None and not (msg.is_error_frame or msg.is_remote_frame):
                        node.now = perf() - t0
                        node._handle_command(bytes(msg.data))
                    msg = bus.recv(0.0)
                now = perf() - t0
                for n in self.nodes:
                    n.now = now
                    n._timers()
            except can.CanError as exc:  # a real node counts a bus error and serves on
                self.bus_errors += 1
                if self.bus_errors == 1 or self.bus_errors % 1000 == 0:
                    LOG.warning("stage: CAN error %d while serving: %s", self.bus_errors, exc)

    def start(self) -> None:
        """Serve on the wall clock in the background (one thread for a shared bus); ``stop()``."""
        if self.bus is None:
            for n in self.nodes:
                n.start()
            return
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve_shared, args=(self._stop, None), daemon=True)
        self._thread.start()

    def stop(self) -> None:
        if self.bus is None:
            for n in self.nodes:
                n.stop()
            return
        if getattr(self, "_stop", None) is not None:
            self._stop.set()
            self._thread.join(timeout=2)

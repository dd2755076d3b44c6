"""A simulated stage of several axes: one ``PiezoNode`` per axis, each with its node id and bus,
the axes' voltages coupled (``hil.stage``: axis i's actuator sees ``v_i + sum_j C_ij v_j``).

Each node keeps the whole contract on its own identifiers; the coupling is the only thing they
share (each reads the others' present amplifier output when it steps its physics)."""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence

import can
import numpy as np

from firmware_sim.faults import FaultConfig
from firmware_sim.node import PiezoNode
from hil import protocol as P
from hil.stage import Stage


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
    ) -> None:
        if len(buses) != len(stage.axes):
            raise ValueError(f"{len(stage.axes)} axes need {len(stage.axes)} buses, got {len(buses)}")
        codec = codec or P.Codec()
        self.stage = stage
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
        for node in self.nodes:
            node.step()

    @property
    def wall0(self) -> float:
        return self.nodes[0].wall0

    @property
    def now(self) -> float:
        return self.nodes[0].now

    def serve(self, stop: threading.Event, duration: float | None = None) -> None:
        """On the wall clock: each node in a thread of its own until ``stop`` (or ``duration``)."""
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

    def start(self) -> None:
        for n in self.nodes:
            n.start()

    def stop(self) -> None:
        for n in self.nodes:
            n.stop()

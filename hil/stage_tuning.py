"""Procedure 2 on every axis of a stage in the same experiments.

Each axis runs its own Procedure 2 (``hil.tuning.tune_hysteresis``, in a thread of its own) on a
``Runner`` whose experiments go through one coordinator: it waits until every axis still tuning
has asked for its next experiment, runs them all as one stage experiment (``hil.stage_run``: every
axis's staircase and trial feedforward in the same ticks, the coupling's inverse in the
feedforward, an axis that is done held at 0), and hands each axis its own error. So N axes take as
many experiments as the slowest axis alone, not N times as many, and each axis is tuned while the
others move, as it will run. Results: each axis's tuning folder (``OUT/AXIS/``: its experiments,
``tuning.json``, figure) and ``OUT/tuned_stage.toml``, the stage with the tuned weights.
"""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from hil.bus import BusConfig
from hil.errors import LoopError, TuningError
from hil.files import claim_folder
from hil.model import Controller
from hil.seams import Feedforward
from hil.stage import Stage
from hil.stage_run import StageRun, run_stage
from hil.trajectories import Trajectory
from hil.tuning import TuningResult, tune_hysteresis
from hil.tuning_runner import Runner


@dataclass
class _Ask:
    traj: Trajectory
    ff: Feedforward
    controller: Controller
    parameter: str
    value: float
    record: Path


class _Coordinator:
    """Runs the axes' experiments together: one stage experiment for every axis that asks."""

    def __init__(self, stage: Stage, bus: BusConfig, sim_stage: Stage | None, rate: float, decouple: bool):
        self.stage, self.bus, self.sim_stage, self.rate, self.decouple = stage, bus, sim_stage, rate, decouple
        self.asks: queue.Queue[tuple[str, _Ask]] = queue.Queue()
        self.replies: dict[str, queue.Queue[Any]] = {a: queue.Queue(maxsize=1) for a in stage.names}
        self.experiments = 0

    def ask(self, axis: str, ask: _Ask) -> np.ndarray:
        """From an axis's thread: its experiment's tracking error [m per tick] once all have run."""
        self.asks.put((axis, ask))
        out = self.replies[axis].get()
        if isinstance(out, BaseException):
            raise out
        return out

    def serve(self, threads: dict[str, threading.Thread]) -> None:
        """Until every axis's tuning has ended: gather one ask of each axis still tuning, run them."""
        while True:
            pending: dict[str, _Ask] = {}
            while any(a not in pending and th.is_alive() for a, th in threads.items()):
                try:
                    axis, ask = self.asks.get(timeout=0.05)
                    pending[axis] = ask
                except queue.Empty:
                    continue
            while not self.asks.empty():  # an ask that came as its thread was seen ending
                axis, ask = self.asks.get_nowait()
                pending[axis] = ask
            if not pending:
                return
            self._run(pending)

    def _run(self, pending: dict[str, _Ask]) -> None:
        self.experiments += 1
        try:
            res = run_stage(
                StageRun(
                    self.stage,
                    {a: k.traj for a, k in pending.items()},
                    rate=self.rate,
                    bus=self.bus,
                    sim_stage=self.sim_stage,
                    seed=self.experiments,
                    decouple=self.decouple,
                    feedforwards={a: k.ff for a, k in pending.items()},
                    controllers={a: k.controller for a, k in pending.items()},
                    records={a: k.record for a, k in pending.items()},
                    meta={"tuning": "hysteresis", "stage_experiment": self.experiments},
                ),
            )
        except (LoopError, TuningError) as exc:
            err = TuningError(f"stage experiment {self.experiments} stopped: {type(exc).__name__}: {exc}")
            for a in pending:
                self.replies[a].put(err)
            return
        dt = 1.0 / self.rate
        for a, k in pending.items():
            n = max(1, int(round(k.traj.duration / dt)))
            self.replies[a].put(res.errors[a][:n])


class _AxisRunner(Runner):
    """One axis's ``Runner``: its experiments recorded in its folder, run with the others'."""

    def __init__(self, coordinator: _Coordinator, axis: str, stage: Stage, out: Path, rate: float) -> None:
        super().__init__(
            stage.axes[axis],
            out,
            bus=coordinator.bus,
            sim_model=stage.axes[axis],
            rate=rate,
            progress=False,
            kind="hysteresis",
        )
        self.coordinator, self.axis = coordinator, axis

    def __call__(
        self, traj: Trajectory, ff: Feedforward, controller: Controller, parameter: str, value: float
    ) -> tuple[float, np.ndarray, str]:
        k = len(self.steps) + 1
        rec = self.out / "experiments" / f"{k:04d}_{parameter}.csv"
        e = self.coordinator.ask(self.axis, _Ask(traj, ff, controller, parameter, value, rec))
        return 1.0 / self.rate, e, str(rec)


@dataclass
class StageTuning:
    """What ``tune_stage`` found: each axis's result, the stage experiments run, the tuned file."""

    results: dict[str, TuningResult]
    experiments: int
    stage_file: str


def tune_stage(
    stage: Stage,
    out: str | Path,
    *,
    bus: BusConfig | None = None,
    sim_stage: Stage | None = None,
    decouple: bool = True,
    **tuning: Any,
) -> StageTuning:
    """Procedure 2 on every axis of ``stage`` in the same experiments; ``tuning``: the options of
    ``hil.tuning.tune_hysteresis`` (mode, step_fraction, start, ...), the same for every axis."""
    out = Path(out)
    claim_folder(out)
    names = stage.names
    rate = stage.axes[names[0]].controller.rate
    coord = _Coordinator(stage, bus or BusConfig(), sim_stage, rate, decouple)
    runners = {a: _AxisRunner(coord, a, stage, out / a, rate) for a in names}
    results: dict[str, TuningResult] = {}
    failures: dict[str, BaseException] = {}

    def tune(axis: str) -> None:
        try:
            results[axis] = tune_hysteresis(runners[axis], **tuning)
        except BaseException as exc:  # noqa: BLE001 - said below, after the other axes ended
            failures[axis] = exc

    threads = {a: threading.Thread(target=tune, args=(a,), daemon=True, name=f"tune-{a}") for a in names}
    for th in threads.values():
        th.start()
    try:
        coord.serve(threads)
    finally:
        for th in threads.values():
            th.join(5)
        for r in runners.values():
            r.close()
    if failures:
        axis, exc = next(iter(failures.items()))
        if isinstance(exc, (ValueError, TuningError)):
            raise type(exc)(f"axis {axis}: {exc}") from None
        raise exc
    tuned = Stage(
        {
            a: replace(
                stage.axes[a],
                thresholds=list(map(float, results[a].thresholds or [])),
                weights=list(map(float, results[a].weights or [])),
                effects={},
            )
            for a in names
        },
        dict(stage.node_ids),
        stage.coupling.copy(),
        str(out / "tuned_stage.toml"),
    )
    path = tuned.save(out / "tuned_stage.toml")
    return StageTuning(results, coord.experiments, str(path))

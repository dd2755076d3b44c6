"""The runner of a tuning run: one closed-loop experiment per call, over CAN through the loop,
each recorded in ``OUT/experiments/`` (CSV + sidecar, optionally the CAN traffic), ``OUT/tuning.json``
rewritten after each (so a stopped run keeps what it did), a progress bar, and the demagnetising
prefix a real actuator needs before each experiment. The procedures are in ``hil.tuning``.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from hil.bus import BusConfig
from hil.errors import BadInput, BusError, LoopError, TuningError
from hil.experiment import Experiment, run
from hil.files import atomic_write_text, claim_folder
from hil.model import Controller, Model, load_model
from hil.seams import Feedforward
from hil.trajectories import Trajectory, demagnetised

LOG = logging.getLogger(__name__)

DEMAG_PERIOD = 0.05  # s: the shortest cycle of the demagnetising sine (20 Hz)

__all__ = ["Runner", "TuningStep"]


@dataclass
class TuningStep:
    """One closed-loop experiment: the parameter under test, its value, the asymptotic errors."""

    index: int
    parameter: str
    value: float
    errors: list[float]
    score: float  # the signed asymptotic error the procedure judges [m or -]
    record: str | None = None


class Runner:
    """Runs and records the experiments of one tuning run; writes ``tuning.json`` after each."""

    def __init__(
        self,
        model: Model,
        out_dir: str | Path,
        *,
        bus: BusConfig | None = None,
        sim_model: Model | None = None,
        rate: float | None = None,
        log: bool | str = False,
        progress: bool = True,
        seed: int = 0,
        kind: str = "tuning",
        faults: object | None = None,
        demag_cycles: int | None = None,
        demag_period: float = DEMAG_PERIOD,
        rt_priority: int | None = None,
    ) -> None:
        self.model = model
        self.out = Path(out_dir)
        self.out.parent.mkdir(parents=True, exist_ok=True)
        claim_folder(self.out)
        (self.out / "experiments").mkdir(exist_ok=True)
        self.bus = bus or BusConfig()
        # on the virtual bus the simulated actuator is the default model unless told otherwise,
        # never the host's guess
        self.sim_model = sim_model if sim_model is not None else load_model()
        self.rate = rate if rate is not None else model.controller.rate
        self.log = bool(log)
        self.log_suffix = log if isinstance(log, str) else ".blf"  # python-can's format, by suffix
        self.seed = seed
        self.kind = kind
        self.rt_priority = rt_priority  # real-time runs: the loop's thread SCHED_FIFO at this priority
        self.faults = faults  # fault injection on the simulated node (tests, rehearsals)
        # cycles of the demagnetising sine before each experiment: 10 on a real bus, 0 on the
        # simulator (every experiment gets a fresh, virgin node); needs a bipolar amplifier
        if demag_cycles is None:
            demag_cycles = 0 if self.bus.resolved().interface == "virtual" else 10
        if demag_cycles < 0:
            raise BadInput(f"demag_cycles must be 0 or more, got {demag_cycles}")
        self.demag_cycles = int(demag_cycles)
        self.demag_period = float(demag_period)  # the shortest cycle [s]; at least each hold
        self.steps: list[TuningStep] = []
        self.traces: list[tuple[str, np.ndarray]] = []
        self._bar = None
        if progress:
            from tqdm import tqdm

            self._bar = tqdm(desc=f"{kind} experiments", unit="exp", leave=False)

    def __call__(
        self, traj: Trajectory, ff: Feedforward, controller: Controller, parameter: str, value: float
    ) -> tuple[float, np.ndarray, str]:
        """One experiment, recorded in ``OUT/experiments/``; returns ``(dt, e, record)``: the
        tick [s], the tracking error [m] per tick (NaN where a tick was missed) and the CSV path."""
        k = len(self.steps) + 1
        LOG.debug("experiment %d: %s = %.6g", k, parameter, value)
        name = f"{k:04d}_{parameter}"
        rec = self.out / "experiments" / f"{name}.csv"
        model = replace(self.model, controller=controller)
        exp = Experiment(
            model,
            traj,
            rate=self.rate,
            feedforward=ff,
            bus=self.bus,
            sim_model=self.sim_model,
            record=rec,
            log=(self.out / "experiments" / f"{name}{self.log_suffix}") if self.log else None,
            seed=self.seed + k,
            faults=self.faults,
            rt_priority=self.rt_priority,
            meta={"tuning": self.kind, "parameter": parameter, "value": value},
            # the host's weights are the guess being tuned: a response far from their prediction is
            # what tuning is for, not an encoder scale (hil.safety.ScaleCheck)
            check_scale=False,
        )
        try:
            res = run(exp)
        except (LoopError, BusError) as exc:
            if isinstance(exc, BadInput):  # a bus that cannot exist as configured: no experiment ran
                raise
            self.save()
            raise TuningError(
                f"experiment {k} ({parameter} = {value:.6g}) stopped: {type(exc).__name__}: {exc}; the "
                f"{len(self.steps)} experiments already done are in {self.out}"
            ) from exc
        if self._bar is not None:
            self._bar.update(1)
        e = res.e if res.e is not None else np.empty(0)
        return 1.0 / self.rate, e, str(rec)

    def with_demag(self, traj: Trajectory, hold: float) -> Trajectory:
        """``traj`` after the demagnetising prefix (``demag_cycles`` cycles of at least
        ``demag_period`` and ``hold`` seconds); ``traj`` itself when ``demag_cycles`` is 0."""
        if not self.demag_cycles:
            return traj
        from hil.validate import check_demag

        period = max(hold, self.demag_period)
        check_demag(self.demag_cycles, period, self.rate, traj.duration, duration_from="the experiment")
        return demagnetised(traj, self.demag_cycles, period, 1.0 / self.rate)

    def record(self, step: TuningStep, e: np.ndarray) -> None:
        """Keep one judged experiment and rewrite ``tuning.json``."""
        self.steps.append(step)
        self.traces.append((f"{step.parameter} = {step.value:.4g}", e))
        self.save()

    def save(self, **extra: object) -> None:
        """Rewrite ``OUT/tuning.json``: every step so far, plus ``extra``."""
        doc = {"kind": self.kind, "steps": [asdict(s) for s in self.steps], **extra}
        atomic_write_text(self.out / "tuning.json", json.dumps(doc, indent=2))

    def close(self) -> None:
        """Close the progress bar."""
        if self._bar is not None:
            self._bar.close()

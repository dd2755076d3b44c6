"""The Fig. 8 comparison: a triangle in closed loop with (a) feedback only, (b) feedforward from the
classical identification plus feedback, (c) feedforward from Procedure 2 plus feedback.

With a perfect PI model both feedforwards are perfect, so the comparison is run on a simulated rig
that has effects the PI model lacks (by default creep, a resonance and encoder noise).
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np

from hil import plots
from hil.bus import BusConfig
from hil.control import HysteresisFeedforward
from hil.experiment import Experiment, make_feedforward, run
from hil.formats import load_recording
from hil.identify import identify
from hil.model import Model, load_model, worse_problem
from hil.trajectories import triangle
from hil.tuning import Runner, equidistant_thresholds, tune_hysteresis

RIG_EFFECTS = {
    "creep": {"gains": [1.5e-9], "taus": [0.4]},
    "dynamics": {"f_n": 300.0, "zeta": 0.3},
}
RIG_NOISE = 1.0e-9  # m rms


def default_rig() -> Model:
    """The default actuator plus creep, a resonance and encoder noise."""
    rig = copy.deepcopy(load_model())
    rig.effects = copy.deepcopy(RIG_EFFECTS)  # type: ignore[arg-type]
    rig.encoder.noise = RIG_NOISE
    return rig


def compare(
    out: str | Path,
    *,
    host: Model | None = None,
    rig: Model | None = None,
    n_operators: int = 4,
    mode: str = "auto",
    period: float = 2.0,
    periods: float = 2.0,
    realtime: bool | None = None,
    bus: BusConfig | None = None,
    progress: bool = False,
    rt_priority: int | None = None,
    augmented: bool = False,
) -> dict:
    """Identify, tune, then run the three cases; returns the table and writes the plot.

    ``realtime`` applies to the three final runs; identification and tuning run lock-step on the
    in-process virtual bus (and in real time on any other bus); ``rt_priority`` is the real-time
    runs' SCHED_FIFO priority (``hil.clocks.rt_priority``). ``augmented``: a fourth case, the
    augmented feedforward (``hil.compensation``) of the model ``hil diagnose`` makes of the
    identification experiment's recording (against the identified model).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    host = host or load_model()
    rig = rig or default_rig()
    bus = bus or BusConfig("virtual", "compare-feedforward")
    a = host.amplifier
    r = equidistant_thresholds(n_operators, a.v_max)
    stroke_guess = float(np.sum(np.asarray(host.weights) * (0.8 * a.v_max - np.asarray(host.thresholds))))
    amp = stroke_guess
    duration = period * periods

    def closed_loop(name, ff, use_ff=True, traj=None, rt=None):
        exp = Experiment(
            host,
            traj or triangle(amp, period, duration),
            use_feedforward=use_ff,
            feedforward=ff,
            bus=bus,
            sim_model=rig,
            record=out / f"{name}.csv",
            realtime=rt,
            seed=7,
            rt_priority=rt_priority,
        )
        return run(exp)

    # (b) the classical route: an identification experiment (feedback only, a slow triangle), NNLS
    ident_run = closed_loop(
        "identification_experiment", None, use_ff=False, traj=triangle(amp, 2 * period, 2 * period)
    )
    rec = load_recording(ident_run.record)
    ident = identify(rec.u, rec.y, thresholds=r, train_fraction=0.7)
    w_ident = np.maximum(ident.weights, 0.0)
    if w_ident[0] <= 0:
        w_ident[0] = 1e-3 * max(w_ident.max(), 1e-12)
    if augmented:  # the identification's recording diagnosed (in a worker) while Procedure 2 runs
        from concurrent.futures import ProcessPoolExecutor

        nominal = copy.deepcopy(host)
        nominal.thresholds, nominal.weights = [float(x) for x in r], [float(x) for x in w_ident]
        diag_rec = ident_run.record
        pool = ProcessPoolExecutor(max_workers=1)
        diagnosis = pool.submit(_diagnosed, str(diag_rec), nominal)
    # (c) Procedure 2 on the same rig
    runner = Runner(host, out / "procedure2", bus=bus, sim_model=rig, progress=progress)
    tuned = tune_hysteresis(runner, thresholds=r, mode=mode)
    assert tuned.weights is not None  # Procedure 2 always returns weights
    if augmented:  # done before the real-time runs: nothing of it competes with them
        aug_model, found = diagnosis.result()
        pool.shutdown()
    cases = {
        "feedback only": (None, False),
        "identification [9] + feedback": (HysteresisFeedforward(r, w_ident, a.v_min, a.v_max), True),
        "Procedure 2 + feedback": (HysteresisFeedforward(r, tuned.weights, a.v_min, a.v_max), True),
    }
    table, traces = {}, {}
    for label, (ff, use) in cases.items():
        name = label.split()[0].lower().replace("[9]", "")
        res = closed_loop(f"fig8_{name}", ff, use, rt=realtime)
        traces[label] = (res.t, res.e)
        table[label] = {
            "max_abs_error_m": res.stats.max_abs_error_m,
            "rms_error_m": res.stats.rms_error_m,
            "missed_pct": res.stats.missed_pct,
        }
    diagnosed: dict = {}
    if augmented:
        label = "augmented (diagnosis) + feedback"
        worse = worse_problem(aug_model)
        # a diagnosis that did worse on its report data than the identified model: the row runs the
        # identified model, as hil run refuses the other (said in the result)
        aug_ff = make_feedforward(nominal if worse else aug_model, dt=1.0 / host.controller.rate)
        res = closed_loop("fig8_augmented", aug_ff, True, rt=realtime)
        traces[label] = (res.t, res.e)
        table[label] = {
            "max_abs_error_m": res.stats.max_abs_error_m,
            "rms_error_m": res.stats.rms_error_m,
            "missed_pct": res.stats.missed_pct,
        }
        diagnosed = {
            "effects": found,
            "feedforward": aug_ff.describe(),
            "recording": str(diag_rec),
            "worse": worse,  # None, or why the identified model ran in its place
        }
    plot = plots.error_traces(
        out / "fig8_comparison.png",
        traces,
        (res.t, res.y_ref),
        "Fig. 8: triangle on a rig with creep, a resonance and encoder noise",
    )
    return {
        "table": table,
        "identified_weights": w_ident.tolist(),
        "identification_fit_rms_m": ident.fit_rms,
        "tuned_weights": tuned.weights,
        "thresholds": r,
        "tuning_experiments": tuned.experiments,
        "rig_effects": rig.effects,
        "rig_noise_m": rig.encoder.noise,
        "plot": str(plot),
        **({"diagnosis": diagnosed} if augmented else {}),
    }


def _diagnosed(record: str, model: Model) -> tuple[Model, list[str]]:
    """``hil diagnose`` of one recording against ``model``: the augmented model and the effects
    found (in a worker process: only these two come back)."""
    from hil.diagnose import diagnose

    d = diagnose(load_recording(record), model, warmup=0.5)
    return d.model, list(d.effects)


def print_table(result: dict) -> None:
    print(f"    {'case':32s} {'max |e| [nm]':>13s} {'rms e [nm]':>11s} {'missed ticks %':>15s}")
    for label, v in result["table"].items():
        print(
            f"    {label:32s} {v['max_abs_error_m'] * 1e9:13.2f} {v['rms_error_m'] * 1e9:11.2f} "
            f"{v['missed_pct']:15.2f}"
        )

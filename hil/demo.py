"""``hil demo``: the whole story on the simulator, no hardware, no arguments."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil import plots, trajectories
from hil.experiment import Experiment, run
from hil.hysteresis import InverseFeedforward, PrandtlIshlinskii
from hil.model import load_model
from hil.recording import load_recording


def demo(out: Path, seconds: float = 4.0) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"piezo-hil demo: plots and recordings go to {out.resolve()}/")

    # 1. the hysteresis core: Example 2 of the paper
    files = plots.example2(out)
    print(f"[1] Example 2 (Fig. 4-6): {', '.join(f.name for f in files)}")

    # 2. the exact inverse is an identity on the default model
    model = load_model()
    pi = PrandtlIshlinskii(model.thresholds, model.weights)
    rng = np.random.default_rng(1)
    y_d = np.abs(np.cumsum(rng.normal(0, 5e-8, 5000)))
    u_ff = InverseFeedforward(model.thresholds, model.weights).run(y_d)
    err = np.max(np.abs(pi.simulate(u_ff) - y_d))
    print(f"[2] exact inverse feedforward on a random 5000-sample y_d: max |PI(u_ff) - y_d| = {err:.2e} m")

    # 3. Fig. 8 story in real time on the simulated CAN node
    traj = trajectories.by_name("triangle", model, seconds)
    rows, runs = [], {}
    for label, use_ff in (("feedback only", False), ("feedback + feedforward", True)):
        rec = out / ("fb_only.csv" if not use_ff else "fb_ff.csv")
        res = run(
            Experiment(model, traj, duration=seconds, use_feedforward=use_ff, record=rec, realtime=True)
        )
        s = res.stats
        r = load_recording(rec)
        runs[label] = (r.t, r["e"])
        rows.append((label, s.max_abs_error_m, s.rms_error_m, s.rate_hz, s.missed_pct, s.jitter_p99_us))
    ref = load_recording(out / "fb_ff.csv")
    plots.error_traces(
        out / "fig8_tracking_error.png",
        runs,
        (ref.t, ref["y_ref"]),
        "triangle on the simulated node over CAN (real time, 1 kHz)",
    )
    print(
        f"[3] triangle reference over CAN, real time, {seconds:g} s each "
        f"(encoder resolution {model.encoder.resolution * 1e9:.3f} nm):"
    )
    print(
        f"    {'case':24s} {'max |e| [nm]':>13s} {'rms e [nm]':>11s} {'rate [Hz]':>10s} "
        f"{'missed %':>9s} {'jitter p99 [us]':>16s}"
    )
    for label, mx, rms, rate, missed, jit in rows:
        print(f"    {label:24s} {mx * 1e9:13.2f} {rms * 1e9:11.2f} {rate:10.1f} {missed:9.2f} {jit:16.1f}")
    print(f"    plot: {out / 'fig8_tracking_error.png'}")
    return {label: {"max": mx, "rms": rms} for label, mx, rms, *_ in rows}

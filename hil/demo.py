"""``hil demo``: the whole story on the simulator, no hardware, no arguments."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil import plots
from hil.clocks import permitted_rt_priority
from hil.compare import compare, print_table
from hil.files import claim_folder
from hil.hysteresis import InverseFeedforward, PrandtlIshlinskii
from hil.model import load_model

DEMO_RT_PRIORITY = 50  # the real-time runs' SCHED_FIFO priority, where the kernel permits it


def demo(out: Path, seconds: float = 4.0) -> dict:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    claim_folder(out, owner="demo")  # its scratch folder: the next demo rewrites it, nothing else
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

    # 3. Fig. 8 story over CAN: identification vs Procedure 2 on a rig with unmodelled effects
    print("[3] Fig. 8 on a simulated rig with creep, a 300 Hz resonance and 1 nm encoder noise:")
    print(
        "    identification experiment and Procedure 2 tuning (auto mode), lock-step over the "
        "virtual CAN bus ..."
    )
    prio = permitted_rt_priority(DEMO_RT_PRIORITY)  # where permitted (root, CAP_SYS_NICE)
    result = compare(
        out / "fig8", period=seconds / 2, periods=2, realtime=True, rt_priority=prio, augmented=True
    )
    how = f"SCHED_FIFO {prio}" if prio else "an ordinary task: no real-time priority permitted here"
    print(
        f"    Procedure 2 took {result['tuning_experiments']} closed-loop experiments; final runs in real "
        f"time at 1 kHz, {seconds:g} s each, {how} "
        f"(encoder resolution {model.encoder.resolution * 1e9:.3f} nm):"
    )
    print_table(result)
    d = result["diagnosis"]
    found = ", ".join(d["effects"]) or "nothing"
    if d.get("worse"):
        print(
            f"    fourth row: hil diagnose of the identification run: {found}; its model did worse than "
            "the identified one on the held-out block, so the row runs the identified model"
        )
    else:
        print(
            f"    fourth row: hil diagnose of the identification run: {found}; "
            f"its augmented feedforward inverted {', '.join(d['feedforward'].get('ran', ['hysteresis']))}"
        )
    print(f"    plot: {result['plot']}")
    return result

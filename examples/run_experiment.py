"""Wire a closed-loop experiment, run it, read the result, plot it.

On the in-process virtual bus (the default without a python-can configuration) a simulated node
is attached and the loop runs lock-step: deterministic and faster than real time. Point
``BusConfig`` at ``socketcan``/``can0`` and the same code drives a rig in real time.
"""

from pathlib import Path

import numpy as np

import hil
from hil import trajectories

OUT = Path("example-output")

model = hil.load_model()  # the packaged default; hil.load_model("my_stage.toml") for yours
triangle = trajectories.by_name("triangle", model, duration=2.0)  # y_ref(t) [m]

exp = hil.Experiment(
    model,
    triangle,
    rate=1000.0,  # Hz
    bus=hil.BusConfig("virtual", "example-run"),
    record=OUT / "triangle.csv",  # CSV + JSON sidecar, flushed row by row
)
result = hil.run(exp)  # the output ends at 0 V and disabled, whatever happens

s = result.stats
print(f"{s.ticks} ticks, stop: {s.stop_reason}")
print(f"max |e| = {s.max_abs_error_m * 1e9:.2f} nm, rms = {s.rms_error_m * 1e9:.2f} nm")
print(f"rejected frames: {s.rejected_total}, stale ticks: {s.stale_ticks}")

# the error per tick is on the result; everything else is in the recording
rec = hil.load_recording(result.record)
print("recorded columns:", ", ".join(rec.columns), f"({rec.t.size} rows)")
assert np.allclose(rec["e"], result.e)

# the same loop with feedback only, for comparison, and both in one figure
fb = hil.run(
    hil.Experiment(
        model,
        triangle,
        use_feedforward=False,
        bus=hil.BusConfig("virtual", "example-run"),
        record=OUT / "feedback_only.csv",
    )
)
print(f"feedback only: max |e| = {fb.stats.max_abs_error_m * 1e9:.0f} nm")
png = hil.plot_recordings(
    {"feedforward + feedback": rec, "feedback only": hil.load_recording(fb.record)},
    OUT / "triangle.png",
)
print("figure:", png)

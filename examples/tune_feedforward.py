"""Tune the feedforward in closed loop (the paper's Procedure 2, auto mode) from a rough guess.

The tuner only talks to the bus: on the virtual bus the simulated actuator is the default model,
while the host starts from weights that are off by up to 40 %. Each tuning step is one experiment
through the loop, recorded under ``OUT/experiments``.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np

import hil

OUT = Path("example-output") / "tuning"

truth = hil.load_model()  # what the simulated node runs
guess = replace(truth, weights=(np.array(truth.weights) * [1.4, 0.7, 1.3, 0.6]).tolist())

runner = hil.Runner(guess, OUT, bus=hil.BusConfig("virtual", "example-tune"), progress=False)
try:
    result = hil.tune_hysteresis(runner, mode="auto")  # secant search on the asymptotic error
finally:
    runner.close()

print(f"{result.experiments} experiments; tuned model: {result.model_file}; figure: {result.plot}")
for j, (w, w0, g) in enumerate(zip(result.weights, truth.weights, guess.weights, strict=True), 1):
    print(f"w{j}: guess {g:.3e}  tuned {w:.3e}  true {w0:.3e} m/V  ({100 * (w / w0 - 1):+.1f} %)")

# the tuned feedforward is a plain object: use it, print it, paste it back
ff = hil.InverseFeedforward(result.thresholds, result.weights, u_min=-250.0, u_max=250.0)
print(repr(ff))
tuned = hil.load_model(result.model_file)
run = hil.run(
    hil.Experiment(
        tuned,
        hil.trajectories.by_name("triangle", tuned, 1.0),
        bus=hil.BusConfig("virtual", "example-tune"),
        sim_model=truth,
    )
)
print(f"triangle with the tuned feedforward: max |e| = {run.stats.max_abs_error_m * 1e9:.1f} nm")

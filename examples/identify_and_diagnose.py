"""Identify a PI model from a recording, then ask where the simulator and the "rig" part.

The rig here is the simulator with creep added, which a PI model lacks. One closed-loop run over
CAN records an excitation; the classical identification (non-negative least squares, Kuhnen)
fits weights; the diagnosis replays the recording through the nominal model and names what is
missing.
"""

import copy
from pathlib import Path

import hil
from firmware_sim.truth_rig import excitation
from hil.diagnose import diagnose
from hil.identify import identify

OUT = Path("example-output")

model = hil.load_model()
rig = copy.deepcopy(model)
rig.encoder.noise = 1e-9  # m rms
rig.effects = {"creep": {"gains": [1.5e-9], "taus": [0.4]}}  # what the PI model lacks

t, u = excitation(6.0, 1e-3, 0)  # s, V: a rich input
y_ref = hil.PrandtlIshlinskii(model.thresholds, model.weights).simulate(u)
res = hil.run(
    hil.Experiment(
        model,
        hil.Trajectory(t, y_ref, "excitation"),
        sim_model=rig,
        bus=hil.BusConfig("virtual", "example-diagnose"),
        record=OUT / "excitation.csv",
    )
)
rec = hil.load_recording(res.record)

ident = identify(rec.u, rec.y, n_thresholds=4)
print(
    f"identified (the classical baseline): weights {[f'{w:.3g}' for w in ident.weights]} m/V, "
    f"held-out rms {ident.heldout_rms * 1e9:.1f} nm"
)
ident.to_model(model.amplifier, base=model, source=str(res.record)).save(OUT / "identified.toml")

# the diagnosis: replay the recording through the nominal model and name what it lacks
d = diagnose(rec, model)
far = d.how_far
print(f"verdict: {d.verdict}; effects: {d.effects}")
print(f"held-out rms {far['rms_before'] * 1e9:.1f} nm -> {far['rms_after'] * 1e9:.1f} nm with the effect in")

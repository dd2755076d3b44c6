"""Watch the bus while a loop runs: what ``hil monitor`` shows, from Python.

A ``Monitor`` decodes every frame it is fed with the DBC; here it listens on the same virtual
channel as the experiment, which publishes its tracking error in ``LoopStatus`` frames.
"""

import hil
from hil import trajectories
from hil.bus import drain
from hil.monitor import Monitor, render

model = hil.load_model()
bus = hil.BusConfig("virtual", "example-monitor")
listener = hil.open_bus(bus)  # one more participant on the bus: it only listens
try:
    exp = hil.Experiment(
        model,
        trajectories.by_name("triangle", model, duration=1.0),
        use_feedforward=False,  # feedback only: an error worth watching
        bus=bus,
        publish_status=True,  # on by default in real time; lock-step runs opt in
    )
    result = hil.run(exp)
    monitor = Monitor(resolution=model.encoder.resolution, window=10.0)
    monitor.feed_all(drain(listener))
finally:
    listener.shutdown()

# plain data, as `hil monitor --once --json` prints it; in lock-step the node stamps its frames
# with simulated time and the host with the wall clock, so only the node's rates read in Hz of
# the run
snap = monitor.snapshot()
print("\n".join(render(snap)))
print(
    f"the loop says rms {result.stats.rms_error_m * 1e9:.2f} nm (every tick), the monitor "
    f"{snap['loop']['rms_error_m'] * 1e9:.2f} nm (every 10th)"
)

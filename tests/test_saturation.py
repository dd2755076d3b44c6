"""A loop that is not in control of its command: a reference faster than the amplifier slews,
refused before tick 0; a command held at (or cycling slowly between) the amplifier's limits on a
reference the model reaches, stopped (``Saturated``) at 0 V and disabled, unless saturation is
asked for; a model whose inverse leads the plant (a delay it has not got), judged without a
division by zero."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from hil import protocol as P
from hil import trajectories as T
from hil.cli import main
from hil.errors import Saturated
from hil.experiment import Experiment, run
from hil.model import load_model
from hil.safety import reach_problem

MODEL = load_model()


def _with(**amp):
    m = copy.deepcopy(MODEL)
    for k, v in amp.items():
        setattr(m.amplifier, k, v)
    return m


def _delayed(T_s: float):
    m = copy.deepcopy(MODEL)
    m.effects = {"delay": {"T": T_s}}
    return m


def test_a_reference_faster_than_the_amplifier_slews_is_refused_before_tick_0(tmp_path, capsys):
    slow = _with(slew_rate=500.0)
    ref = T.by_name("triangle", slow, 1.0).sample(1e-3, 1.0)
    problem = reach_problem(slow, ref, 1e-3)
    assert problem is not None and "slew_rate 500 V/s" in problem, problem
    assert reach_problem(MODEL, ref, 1e-3) is None  # the same reference, no slew limit: runs
    # a step's short slew on a real amplifier (20 V/ms: a few ticks behind) is no reason to refuse
    quick = _with(slew_rate=2e4)
    for name in ("step", "staircase", "triangle"):
        assert reach_problem(quick, T.by_name(name, quick, 2.0).sample(1e-3, 2.0), 1e-3) is None, name
    step = T.by_name("step", slow, 2.0).sample(1e-3, 2.0)  # 117 V at 500 V/s: 0.23 s behind
    assert "would lag it in 26 of the 100 ticks" in reach_problem(slow, step, 1e-3)
    f = tmp_path / "slow.toml"
    f.write_text(slow.to_toml())
    code = main(["run", "--model", str(f), "--duration", "1", "--record", str(tmp_path / "r.csv")])
    err = capsys.readouterr().err
    assert code == 2 and "slew_rate 500 V/s" in err and "--allow-saturation" in err, err
    assert not (tmp_path / "r.csv").exists()  # nothing driven, nothing recorded


def test_a_loop_cycling_slowly_between_the_limits_is_stopped_at_0_V(tmp_path):
    """A plant delay of 10 ms the gains cannot follow: the command swings between the rails every
    50 ticks or so, too slowly for ``Unstable`` and with an error inside its bound; it ran to the
    end, exit 0, with a warning blaming the trajectory."""
    traj = T.by_name("triangle", MODEL, 2.0)
    rec = tmp_path / "r.csv"
    res = run(Experiment(MODEL, traj, duration=2.0, sim_model=_delayed(0.01), record=rec), raise_errors=False)
    assert isinstance(res.error, Saturated), res.stats.stop_reason
    assert res.stats.stop_reason.startswith("Saturated: ") and res.stats.ticks < 2000
    assert res.node.v_out == 0.0 and res.node.state != P.STATE_ENABLED  # left at 0 V, disabled
    side = json.loads(rec.with_suffix(".json").read_text())
    assert side["statistics"]["stop_reason"].startswith("Saturated")
    # asked for (a reference beyond reach run on purpose): runs to the end
    free = run(Experiment(MODEL, traj, duration=2.0, sim_model=_delayed(0.01), rail_share=None))
    assert free.stats.stop_reason == "completed" and free.stats.clipped > 100


def test_hil_run_says_saturated_and_exits_1(tmp_path, capsys):
    plant = tmp_path / "plant.toml"
    plant.write_text(_delayed(0.01).to_toml())
    code = main(["run", "--sim-model", str(plant), "--duration", "2", "--record", str(tmp_path / "r.csv")])
    err = capsys.readouterr().err
    assert code == 1 and "stopped: Saturated: " in err and "beyond the amplifier" not in err, err


@pytest.mark.parametrize("T_s", [0.02, 0.05])
def test_a_model_whose_delay_the_plant_has_not_runs_without_a_division_by_zero(T_s):
    """The encoder-scale check divided by the model's predicted motion, all zero during its delay
    while the plant already moved: ``UnexpectedStop: ZeroDivisionError`` after 17 ticks."""
    model = _delayed(T_s)
    traj = T.by_name("triangle", model, 1.0)
    res = run(Experiment(model, traj, duration=1.0, sim_model=MODEL), raise_errors=False)
    assert "ZeroDivision" not in res.stats.stop_reason and not res.stats.stop_reason.startswith("Unexpected")


def test_the_rail_share_window_ignores_a_short_clip():
    """A step's transient clip of a few ticks is far below the share that stops the loop."""
    from hil.safety import Watchdog

    wd = Watchdog(1e-3)
    for k in range(20):  # 20 ticks at the limit in a 100-tick window: 20 %, runs on
        wd.clipped(100 + k, 1)
    with pytest.raises(Saturated, match="26 of the 100 ticks"):
        for k in range(20, 40):
            wd.clipped(100 + k, 1)
    assert not np.isfinite(wd.error_bound)  # no bound given: only the share stopped it

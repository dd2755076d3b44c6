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
    assert "would lag it in 21 of the 100 ticks" in reach_problem(slow, step, 1e-3)  # SLEW_SHARE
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


def _unipolar(noise: float = 2e-9):
    m = copy.deepcopy(MODEL)
    m.amplifier.v_min, m.amplifier.v_max = 0.0, 150.0
    m.thresholds = [0.0, 37.5, 75.0, 112.5]
    m.weights = [5e-8, 2e-8, 1.33e-8, 0.83e-8]
    m.encoder.noise = noise
    return m


@pytest.mark.parametrize("name", ["step", "staircase"])
def test_a_unipolar_amplifier_at_rest_at_0_V_is_not_saturated(name):
    """At rest a 0..150 V amplifier sits at its lower limit: the feedback's noise clipped there
    stopped every step and staircase (and every tuning) as Saturated at t = 0.07 s. A clip where
    the feedforward itself is at the limit is the reference's own."""
    m = _unipolar()
    res = run(Experiment(m, T.by_name(name, m, 2.0), duration=2.0))
    assert res.stats.stop_reason == "completed" and res.stats.clipped > 0


def test_a_unipolar_amplifier_refuses_procedure_1_steps_below_0_V(tmp_path, capsys):
    """hil tune spring steps both ways from 0 V: on a unipolar amplifier the negative step sat at
    0 V for 40 % of the experiment and the spring came out 4x off, converged, exit 0."""
    f = tmp_path / "uni.toml"
    f.write_text(_unipolar(0.0).to_toml())
    code = main(["tune", "spring", "--model", str(f), "--out", str(tmp_path / "s"), "--no-progress"])
    err = capsys.readouterr().err
    assert (
        code == 2 and "steps both ways from 0 V" in err and "outside the amplifier's [0.0, 150.0] V" in err
    ), err


def test_an_augmented_feedforwards_short_slew_on_a_step_is_not_refused():
    """The augmented feedforward refused a step on a 10 V/ms amplifier for 10 ticks at its slew
    rate, where the PI inverse alone runs it: both now judge a window's share."""
    from hil.experiment import make_feedforward
    from hil.safety import feedforward_problem

    m = _with(slew_rate=1e4)
    m.effects = {"creep": {"gains": [1e-9], "taus": [0.1]}}
    ref = T.by_name("step", m, 2.0).sample(1e-3, 2.0)
    assert feedforward_problem(make_feedforward(m, dt=1e-3), ref, 1e-3) is None
    slow = _with(slew_rate=300.0)
    slow.effects = dict(m.effects)
    tri = T.by_name("triangle", slow, 1.0).sample(1e-3, 1.0)
    assert "most at the slew rate" in feedforward_problem(make_feedforward(slow, dt=1e-3), tri, 1e-3)


def test_a_demag_too_fast_for_the_amplifier_is_named(tmp_path, capsys):
    f = tmp_path / "m.toml"
    f.write_text(_with(slew_rate=1e4).to_toml())
    assert main(["run", "--model", str(f), "--demag", "3", "--record", str(tmp_path / "r.csv")]) == 2
    err = capsys.readouterr().err
    assert "error: --demag 3 (its 20 Hz decaying sine before the trajectory): " in err, err


def test_a_stages_watchdog_names_its_axis():
    from hil.safety import Watchdog

    wd = Watchdog(1e-3, where="axis y: ")
    with pytest.raises(Saturated, match="^axis y: the command was at the amplifier's limits"):
        for k in range(40):
            wd.clipped(k, 1)


def test_a_unipolar_stage_scans_within_its_reach(tmp_path, capsys):
    """raster, circle and lissajous spanned from 0, which a unipolar axis does not come back to
    once moved: always refused. They span where its triangle turns, led in from rest."""
    import hil
    from hil.stage import load_stage

    xy = load_stage(__import__("pathlib").Path(hil.__file__).parent / "data" / "xy_stage.toml")
    doc = xy.to_toml()
    for ax in ("x", "y"):
        doc = doc.replace(
            f"[axis.{ax}.amplifier]\nv_min = -250.0\nv_max = 250.0",
            f"[axis.{ax}.amplifier]\nv_min = 0.0\nv_max = 250.0",
        )
    f = tmp_path / "uni.toml"
    f.write_text(doc)
    assert load_stage(f).axes["x"].amplifier.v_min == 0.0
    for name in ("raster", "circle"):
        code = main(
            ["run", "--model", str(f), "--trajectory", name, "--record", str(tmp_path / f"{name}.csv")]
        )
        assert code == 0, capsys.readouterr().err

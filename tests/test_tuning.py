"""Procedures 1 and 2 through the loop over CAN on the simulator, the auto mode, identification."""

import copy
import json
from dataclasses import replace

import numpy as np
import pytest

from firmware_sim.faults import FaultConfig
from hil.bus import BusConfig
from hil.cli import main
from hil.errors import BadInput
from hil.formats import load_recording as load_dataset
from hil.identify import identify
from hil.model import load_model
from hil.physics import simulate_chain
from hil.trajectories import band_inputs, staircase
from hil.tuning import Runner, TuningError, tune_hysteresis, tune_spring

MODEL = load_model()
TRUE_W = np.array(MODEL.weights)


def _runner(tmp_path, name, host=None, sim=None, **kw):
    return Runner(
        host or MODEL,
        tmp_path / name,
        bus=BusConfig("virtual", f"tune-{name}"),
        sim_model=sim,
        progress=False,
        **kw,
    )


def _guess():
    """A host model whose weights are a rough guess, not the simulator's."""
    return replace(MODEL, weights=(TRUE_W * np.array([1.4, 0.7, 1.3, 0.6])).tolist())


def test_staircase_activates_one_more_operator_per_level():
    r = np.array(MODEL.thresholds)
    a = band_inputs(r, MODEL.amplifier.v_max)
    assert np.all(a[:-1] > r[:-1]) and np.all(a[:-1] < r[1:]) and r[-1] < a[-1] < MODEL.amplifier.v_max
    traj = staircase(r, TRUE_W, MODEL.amplifier.v_max, 0.1)
    levels = [traj.y[np.searchsorted(traj.t, s[0] + 0.05) - 1] for s in traj.segments[1:]]
    assert np.all(np.diff(levels) > 0)
    assert len(staircase(r, TRUE_W, MODEL.amplifier.v_max, 0.1, upto=2).segments) == 3  # rest + 2 levels


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["manual", "auto"])
def test_procedure1_spring_lands_within_one_step(tmp_path, mode):
    k = 3.7e-8  # m/V: a linear spring (one operator with r = 0)
    spring = replace(MODEL, thresholds=[0.0], weights=[k])
    host = replace(MODEL, thresholds=[0.0], weights=[2.5e-8])
    step = 1.0e6
    res = tune_spring(_runner(tmp_path, mode, host, spring), step=step, amplitude=2e-6, mode=mode)
    assert abs(res.c - 1 / k) <= step
    assert res.experiments == len(json.loads((tmp_path / mode / "tuning.json").read_text())["steps"])
    if mode == "auto":
        assert res.experiments <= 5


@pytest.mark.slow
def test_procedure2_manual_recovers_weights_within_2pct(tmp_path):
    res = tune_hysteresis(_runner(tmp_path, "p2m", _guess()), mode="manual", step_fraction=0.02)
    err = np.abs(np.array(res.weights) / TRUE_W - 1)
    assert np.all(err < 0.02), err
    assert res.thresholds == [0.0, 62.5, 125.0, 187.5]
    assert (tmp_path / "p2m" / "tuned_model.toml").exists()
    assert (tmp_path / "p2m" / "tuning_errors.png").exists()
    assert len(list((tmp_path / "p2m" / "experiments").glob("*.csv"))) == res.experiments
    auto = tune_hysteresis(_runner(tmp_path, "p2a", _guess()), mode="auto")
    err_auto = np.abs(np.array(auto.weights) / TRUE_W - 1)
    assert np.all(err_auto < 0.02), err_auto
    assert auto.experiments * 3 <= res.experiments, (auto.experiments, res.experiments)


@pytest.mark.slow
def test_procedure2_with_encoder_noise_within_5pct(tmp_path):
    noisy = copy.deepcopy(MODEL)
    noisy.encoder.noise = 2e-9
    res = tune_hysteresis(_runner(tmp_path, "noise", _guess(), noisy), mode="auto")
    err = np.abs(np.array(res.weights) / TRUE_W - 1)
    assert np.all(err < 0.05), err


@pytest.mark.slow
def test_procedure2_grows_n_when_not_good_enough(tmp_path):
    # a rig with 8 operators; tuning starts with 2 and must grow (step 6)
    rig = replace(MODEL, thresholds=[i * 31.25 for i in range(8)], weights=(np.ones(8) * 0.6e-8).tolist())
    host = replace(MODEL, thresholds=[0.0, 125.0], weights=[1.5e-8, 1.0e-8])
    res = tune_hysteresis(
        _runner(tmp_path, "grow", host, rig), n_operators=2, mode="auto", grow_to=8, target_rms=1e-9
    )
    assert len(res.thresholds) > 2


def test_tuning_bad_input(tmp_path):
    r = _runner(tmp_path, "bad")
    with pytest.raises(ValueError, match="Assumption 5"):
        tune_hysteresis(r, thresholds=[10.0, 100.0])
    with pytest.raises(ValueError, match="too short to settle"):
        tune_hysteresis(r, hold=0.001)
    with pytest.raises(ValueError, match="cannot reach"):
        tune_hysteresis(r, thresholds=[0.0, 260.0])
    with pytest.raises(ValueError, match="outside the amplifier"):
        tune_spring(r, step=1e6, amplitude=1e-3)


def test_faulted_node_during_tuning_keeps_done_experiments(tmp_path):
    # each experiment's node falls silent after 1.3 s: the w1 experiments (two sections) finish,
    # the first w2 experiment (three sections) does not
    runner = _runner(tmp_path, "fault", faults=FaultConfig(silent_at=1.3))
    with pytest.raises(TuningError, match="already done") as info:
        tune_hysteresis(runner, mode="auto", hold=0.5)
    assert "no valid encoder frame" in str(info.value)
    doc = json.loads((tmp_path / "fault" / "tuning.json").read_text())
    assert len(doc["steps"]) >= 2 and all(s["parameter"] == "w1" for s in doc["steps"])
    assert len(list((tmp_path / "fault" / "experiments").glob("*.csv"))) == len(doc["steps"]) + 1


@pytest.mark.slow
def test_cli_tune_json(tmp_path, capsys):
    code = main(
        [
            "tune",
            "hysteresis",
            "--mode",
            "auto",
            "--json",
            "--no-progress",
            "--out",
            str(tmp_path / "cli"),
            "--channel",
            "tune-cli",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert {"weights", "thresholds", "experiments"} <= set(out)
    assert np.all(np.abs(np.array(out["weights"]) / TRUE_W - 1) < 0.02)
    assert load_model(out["model_file"]).weights == out["weights"]
    code = main(
        [
            "tune",
            "spring",
            "--mode",
            "auto",
            "--json",
            "--no-progress",
            "--out",
            str(tmp_path / "cli2"),
            "--sim-model",
            out["model_file"],
            "--channel",
            "tune-cli2",
        ]
    )
    spring = json.loads(capsys.readouterr().out)
    assert code == 0 and {"c", "experiments"} <= set(spring)


def test_identify_recovers_weights_on_simulated_recording():
    t = np.arange(20000) * 1e-3
    u = 240 * np.sin(2 * np.pi * 0.5 * t) * np.minimum(1, t / 4)
    y = simulate_chain(MODEL, t, u) + 3e-6  # with a sensor offset
    ident = identify(u, y, thresholds=MODEL.thresholds)
    np.testing.assert_allclose(ident.weights, TRUE_W, rtol=0.01)
    assert ident.offset == pytest.approx(3e-6, abs=2e-9)
    assert ident.heldout_rms < 2 * MODEL.encoder.resolution


def test_identify_leaves_out_samples_whose_position_was_held():
    t = np.arange(20000) * 1e-3
    u = 240 * np.sin(2 * np.pi * 0.5 * t) * np.minimum(1, t / 4)
    y = simulate_chain(MODEL, t, u)
    measured = np.random.default_rng(3).random(t.size) > 0.3  # 30 % of the ticks had no answer
    held = y.copy()
    for k in np.flatnonzero(~measured):  # a loop recording holds the last measurement there
        held[k] = held[k - 1] if k else 0.0
    biased = identify(u, held, thresholds=MODEL.thresholds)
    ident = identify(u, held, thresholds=MODEL.thresholds, measured=measured)
    assert ident.train_samples + ident.heldout_samples == np.count_nonzero(measured)
    np.testing.assert_allclose(ident.weights, TRUE_W, rtol=0.01)
    assert ident.heldout_rms < 2 * MODEL.encoder.resolution < biased.heldout_rms


def test_identify_pairs_y_with_the_command_it_answers():
    """A loop recording's y[k] answers u[k-1] (y_lag_samples 1): paired so, a fast input is
    identified without the bias of a one-sample shift, through the API and the CLI."""
    t = np.arange(20000) * 1e-3
    u = 240 * np.sin(2 * np.pi * 20 * t) * np.minimum(1, t / 4)  # fast: 1 sample moves u by 15 V
    y = np.concatenate([[0.0], simulate_chain(MODEL, t, u)[:-1]])  # y[k] answers u[k-1]
    lagged = identify(u, y, thresholds=MODEL.thresholds, lag=1)
    np.testing.assert_allclose(lagged.weights, TRUE_W, rtol=0.01)
    assert lagged.lag_samples == 1 and lagged.train_samples + lagged.heldout_samples == t.size - 1
    shifted = identify(u, y, thresholds=MODEL.thresholds)
    assert lagged.heldout_rms < 0.2 * shifted.heldout_rms
    with pytest.raises(BadInput, match="lag of y behind u"):
        identify(u, y, lag=-1)


def test_cli_identify_takes_the_sidecars_lag(tmp_path, capsys):
    rec = tmp_path / "r.csv"
    assert main(["run", "--duration", "1", "--record", str(rec)]) == 0
    capsys.readouterr()
    assert main(["identify", str(rec), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["lag_samples"] == 1  # the sidecar's y_lag_samples
    assert main(["identify", str(rec), "--json", "--lag", "0"]) == 0
    assert json.loads(capsys.readouterr().out)["lag_samples"] == 0


@pytest.mark.parametrize(
    "name", ["dbo_piezo_Model_Vi_Do.dat", "dbo_piezo_Test_Vi_Do_Di.dat", "smarthysteresis_piezo_v150_1hz.csv"]
)
def test_identify_on_real_data(name, real_data):
    rec = load_dataset(real_data / name)
    ident = identify(rec.u, rec.y, 4)
    s = ident.summary()
    assert s["fit_rms_pct_of_span"] < 3 and s["heldout_rms_pct_of_span"] < 3
    linear = np.polyfit(rec.u, rec.y, 1)
    lin_rms = np.sqrt(np.mean((np.polyval(linear, rec.u) - rec.y) ** 2))
    assert ident.fit_rms < 0.6 * lin_rms  # the hysteresis model beats a straight line


def test_cli_identify_and_convert(tmp_path, capsys, real_data):
    csv = tmp_path / "dbo.csv"
    assert main(["convert", str(real_data / "dbo_piezo_Model_Vi_Do.dat"), str(csv)]) == 0
    capsys.readouterr()
    out = tmp_path / "ident.toml"
    assert main(["identify", str(csv), "--n", "4", "--out", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["heldout_rms"] > 0 and load_model(out).thresholds == doc["thresholds"]
    bad = tmp_path / "bad.csv"
    bad.write_text("t,u\n0,1\n1,2\n")
    assert main(["identify", str(bad)]) == 2
    assert "missing column 'y'" in capsys.readouterr().err


@pytest.mark.slow
def test_demagnetising_prefix_keeps_the_result(tmp_path):
    """On a rig each experiment starts with a decaying sine that wipes the memory the previous one
    left; on the simulator (a fresh, virgin node each time) it must not spoil the result."""
    res = tune_hysteresis(_runner(tmp_path, "demag", _guess()), mode="auto", demag_cycles=10)
    assert np.all(np.abs(np.array(res.weights) / TRUE_W - 1) < 0.02)
    rec = np.loadtxt(next((tmp_path / "demag" / "experiments").glob("*.csv")), delimiter=",", skiprows=1)
    assert rec[:, 3].min() < 0  # the prefix drives the reference negative


@pytest.mark.slow
def test_a_tuning_from_an_augmented_model_leaves_its_effects_out_of_the_tuned_model(tmp_path, capsys):
    # hostile test 5: the tuned model kept the starting model's [effects.creep] and [diagnosis];
    # the tuning's PI inverse had taken up the creep already, so it was inverted twice (15.6 nm
    # against 1.1 nm) and the old diagnosis's figures described weights that were gone
    import copy

    aug = copy.deepcopy(MODEL)
    aug.effects = {"creep": {"gains": [1.5e-9], "taus": [0.4]}}
    aug.notes["diagnosis"] = {"verdict": "creep", "report_shrink": 0.9}
    path = tmp_path / "aug.toml"
    aug.save(path)
    argv = ["tune", "hysteresis", "--mode", "auto", "--json", "--no-progress", "--model", str(path)]
    code = main([*argv, "--out", str(tmp_path / "t"), "--sim-model", str(path), "--channel", "tune-aug"])
    out, err = capsys.readouterr()
    doc = json.loads(out)
    assert code == 0 and doc["dropped_effects"] == ["creep"]
    assert "note: the tuned model has no [effects.*]: creep" in err
    tuned = load_model(doc["model_file"])
    assert tuned.effects == {} and "diagnosis" not in tuned.notes
    assert tuned.notes["meta"]["tuning_dropped_effects"] == ["creep"]

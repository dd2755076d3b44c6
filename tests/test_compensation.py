"""The augmented feedforward: each inverse composed with its forward effect is the identity; an
inverse that would be unstable is refused naming the effect; saturation is counted; over CAN."""

import copy
import json
import os

import numpy as np
import pytest

from hil import trajectories as T
from hil.bus import BusConfig
from hil.cli import main
from hil.compensation import AugmentedFeedforward, NotInvertible
from hil.compensation.feedforward import MeasurementCorrection
from hil.effects.interpolation_error import InterpolationError
from hil.experiment import Experiment, run
from hil.model import load_model
from hil.physics import Actuator, AmplifierModel

DT = 1e-3
BASE = load_model()
TIME = np.arange(3000) * DT
# at rest at the start (zero slope), a slow swing and a faster ripple: content up to a few 10 Hz
REF = 8e-6 * (1 - np.cos(2 * np.pi * TIME)) / 2 + 1e-6 * (1 - np.cos(2 * np.pi * 7 * TIME)) / 2

PARTS = {
    "creep": ({"creep": {"gains": [1.5e-9, 1.0e-9], "taus": [0.4, 0.05]}}, {}),
    # a creep of the position (gains a share of it): inverted from the past positions
    "creep_of_position": ({"creep": {"gains": [0.02, 0.015], "taus": [0.4, 0.05], "by_position": 1.0}}, {}),
    "asymmetry": ({"asymmetry": {"levels": [3e-6, 6e-6], "gains": [0.05, 0.03]}}, {}),
    "delay": ({"delay": {"T": 2.7e-3}}, {}),
    "dynamics": ({"dynamics": {"f_n": 150.0, "zeta": 0.05, "tau": 2e-4}}, {}),
    "amplifier": ({}, {"bandwidth": 400.0, "damping": 0.7}),
    "together": (
        {
            "creep": {"gains": [1.5e-9], "taus": [0.4]},
            "asymmetry": {"levels": [3e-6], "gains": [0.05]},
            "dynamics": {"f_n": 300.0, "zeta": 0.3},
            "delay": {"T": 2.4e-3},
        },
        {"bandwidth": 800.0},
    ),
}


def _model(effects, amp=None):
    m = copy.deepcopy(BASE)
    m.effects = copy.deepcopy(effects)
    for k, v in (amp or {}).items():
        setattr(m.amplifier, k, v)
    m.amplifier.dac_resolution = 0.0
    return m


def _plant(model, u):
    """The simulated node's amplifier and actuator, stepped as the node steps them (0 V first)."""
    amp, act = AmplifierModel(model.amplifier, DT), Actuator(model, DT)
    act.step(0.0, 0.0)
    return np.array([act.step(amp.step(x), (k + 1) * DT) for k, x in enumerate(u)])


@pytest.mark.parametrize("name", PARTS)
def test_inverse_then_effect_is_identity(name):
    model = _model(*PARTS[name])
    ff = AugmentedFeedforward(model, DT)
    y = _plant(model, ff.run(REF))
    assert np.max(np.abs(y - REF)) < 5e-9  # of a 9 um swing: the inverse is exact to ~1e-3
    # and without the part's inverse the same effect leaves a far larger error
    plain = AugmentedFeedforward(model, DT, parts=("hysteresis",))
    assert np.max(np.abs(_plant(model, plain.run(REF)) - REF)) > 10 * np.max(np.abs(y - REF))


def test_describe_says_which_parts_ran():
    model = _model({"creep": {"gains": [1e-9], "taus": [0.3]}, "drift": {"rate": 1e-9}})
    d = AugmentedFeedforward(model, DT, parts=("hysteresis",)).describe()
    assert d["kind"] == "augmented" and d["ran"] == ["hysteresis"] and not d["parts"]["creep"]
    d = AugmentedFeedforward(model, DT).describe()
    assert d["ran"] == ["creep", "hysteresis"] and d["left_to_feedback"] == ["drift"]


def test_interpolation_error_corrected_on_the_measurement():
    eff = InterpolationError(amplitude=5e-9, period=0.5e-6, phase=0.3, amplitude2=2e-9)
    y = np.linspace(0, 3e-6, 1001)
    measured = eff.apply(None, None, y)
    corr = MeasurementCorrection(eff)
    back = np.array([corr(v) for v in measured])
    assert np.max(np.abs(back - y)) < 1e-12 < np.max(np.abs(measured - y))


@pytest.mark.parametrize(
    "effects, amp, named",
    [
        ({"asymmetry": {"levels": [1e-6], "gains": [-1.5]}}, {}, "asymmetry"),
        ({"creep": {"gains": [-5e-8], "taus": [0.3]}}, {}, "creep"),
    ],
)
def test_unstable_inverse_refused_naming_the_effect(effects, amp, named):
    with pytest.raises(NotInvertible, match=rf"\[effects\.{named}\]"):
        AugmentedFeedforward(_model(effects, amp), DT)
    # switched off, the model is accepted: the effect is left to the feedback
    AugmentedFeedforward(_model(effects, amp), DT, parts=("hysteresis",))


def test_zero_on_the_unit_circle_refused():
    from hil.compensation.linear import stable_inverse

    with pytest.raises(NotInvertible, match=r"dynamics.*unit circle"):
        stable_inverse("dynamics", np.array([1.0, -2 * np.cos(1.0), 1.0]), np.array([1.0, 0.0, 0.0]))


def test_saturation_counted_for_range_and_slew():
    model = _model({"dynamics": {"f_n": 300.0, "zeta": 0.3}})
    model.amplifier.slew_rate = 2e4  # V/s: 20 V per tick at 1 kHz
    ff = AugmentedFeedforward(model, DT)
    step = np.where(TIME > 0.5, 5e-6, 0.0)  # a step: the inverse wants a jump faster than the slew
    u = ff.run(step)
    assert ff.saturation["slew"] > 0 and ff.saturated >= ff.saturation["slew"]
    assert np.max(np.abs(np.diff(u))) <= 2e4 * DT + 1e-9
    ff = AugmentedFeedforward(model, DT)
    u = ff.run(np.full(100, 1.0))  # 1 m: far beyond the stroke
    assert ff.saturated > 0 and np.all(u <= model.amplifier.v_max)


def test_over_can_the_augmented_model_tracks_near_the_noise(tmp_path):
    rig = _model({"creep": {"gains": [1.5e-9], "taus": [0.4]}, "dynamics": {"f_n": 300.0, "zeta": 0.3}})
    rig.encoder.noise = 1e-9
    traj = T.by_name("triangle", rig, 2.0)

    def one(parts, name):
        exp = Experiment(
            rig,
            traj,
            duration=2.0,
            bus=BusConfig("virtual", f"comp-{name}-{os.getpid()}"),
            ff_parts=parts,
            record=tmp_path / f"{name}.csv",
        )
        return run(exp).stats.rms_error_m

    rms_aug, rms_pi = one(None, "aug"), one(("hysteresis",), "pi")
    assert rms_aug < 1.5e-9 < 3 * rms_aug < rms_pi
    side = json.loads((tmp_path / "aug.json").read_text())
    assert side["feedforward"]["ran"] == ["dynamics", "creep", "hysteresis"]


def test_cli_refuses_an_unstable_model_with_exit_2(tmp_path, capsys):
    m = _model({"creep": {"gains": [-5e-8], "taus": [0.3]}})
    m.save(tmp_path / "bad.toml")
    rec = str(tmp_path / "r.csv")
    rc = main(["run", "--model", str(tmp_path / "bad.toml"), "--duration", "0.1", "--record", rec])
    err = capsys.readouterr().err
    assert rc == 2 and "[effects.creep]" in err and len(err.strip().splitlines()) <= 2
    assert not (tmp_path / "r.csv").exists()


def test_over_can_the_interpolation_error_is_taken_off_before_the_feedback(tmp_path):
    rig = _model({"encoder_error": {"amplitude": 8e-9, "period": 0.5e-6, "phase": 0.4}})
    traj = T.by_name("triangle", rig, 1.0)

    def one(parts, name):
        exp = Experiment(
            rig, traj, duration=1.0, bus=BusConfig("virtual", f"enc-{name}-{os.getpid()}"), ff_parts=parts
        )
        # the error against the corrected measurement: without the correction the feedback chases
        # the encoder's cyclic error (and the recorded error is that error)
        return run(exp).stats.rms_error_m

    on = one(None, "on")
    off = one(("hysteresis",), "off")
    assert on < 0.3 * off


def test_an_augmented_feedforward_that_would_clip_is_refused_before_tick_0(tmp_path, capsys):
    # hostile test 3: a resonance at 0.01 Hz (its inverse's gain 1.8e9) ran 529 of 1,000 ticks at
    # the rail, exit 0, with a warning after the run; the check of the reference's reach saw only
    # the PI inverse. Now the feedforward the run will use is run on the reference before tick 0
    m = copy.deepcopy(BASE)
    m.effects = {"dynamics": {"f_n": 0.01, "zeta": 0.01, "tau": 0.0}}
    path = tmp_path / "dyn.toml"
    m.save(path)
    rec = tmp_path / "r.csv"
    args = ["--model", str(path), "--duration", "1", "--record", str(rec)]
    assert main(["run", *args]) == 2
    err = capsys.readouterr().err
    assert "dyn.toml" in err and "would clip 529 of 1000 commands" in err and "--allow-saturation" in err
    assert not rec.exists()  # nothing driven, nothing written
    assert main(["learn", "--model", str(path), "--duration", "1", "--out", str(tmp_path / "ilc")]) == 2
    assert "would clip" in capsys.readouterr().err and not (tmp_path / "ilc").exists()
    # the user's explicit choice runs it, at the rail, and says so
    assert main(["run", *args, "--allow-saturation", "--channel", "clip-ok"]) == 0
    assert "saturated" in capsys.readouterr().err
    # a sound augmented model runs as before; feedback alone does not use the feedforward
    m.effects = {"creep": {"gains": [1.5e-9], "taus": [0.4]}}
    m.save(path)
    assert main(["run", *args, "--force", "--channel", "clip-creep"]) == 0


def test_ff_off_that_switches_off_nothing_is_refused(tmp_path, capsys):
    # hostile test 15: --ff-off on a model without effects, or beside --no-ff, was taken silently
    rec = str(tmp_path / "r.csv")
    assert main(["run", "--ff-off", "creep", "--duration", "0.2", "--record", rec]) == 2
    assert "has no [effects.*]" in capsys.readouterr().err
    m = copy.deepcopy(BASE)
    m.effects = {"creep": {"gains": [1.5e-9], "taus": [0.4]}}
    m.save(tmp_path / "aug.toml")
    argv = ["run", "--model", str(tmp_path / "aug.toml"), "--no-ff", "--ff-off", "creep", "--record", rec]
    assert main(argv) == 2
    assert "--no-ff runs no feedforward" in capsys.readouterr().err
    # every part off: the PI inverse alone ran, and the sidecar says so as for any other run
    argv = ["run", "--model", str(tmp_path / "aug.toml"), "--ff-off", "creep", "--duration", "0.2"]
    assert main([*argv, "--record", rec, "--channel", "ffoff-all"]) == 0
    assert json.loads((tmp_path / "r.json").read_text())["feedforward"]["ran"] == ["hysteresis"]


def test_model_based_learning_keeps_the_other_parts_in_its_feedforward(tmp_path):
    # hostile test 15: --kind model ran the PI alone as its base, the creep's inverse dropped
    from hil.compensation.ilc import learn

    m = copy.deepcopy(BASE)
    m.effects = {"creep": {"gains": [1.5e-9], "taus": [0.4]}, "dynamics": {"f_n": 300.0, "zeta": 0.3}}
    res = learn(
        m,
        T.by_name("triangle", m, 0.5),
        tmp_path / "l",
        iterations=1,
        kind="model",
        bus=BusConfig("virtual", "ilc-model-parts"),
        sim_model=m,
        progress=False,
    )
    side = json.loads((tmp_path / "l" / "experiments").glob("*.json").__next__().read_text())
    ran = side["feedforward"]["base"]["ran"]
    assert "creep" in ran and "hysteresis" in ran and "dynamics" not in ran, ran
    assert res.rms[-1] < res.rms[0]

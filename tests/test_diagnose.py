"""The sim-to-real diagnosis, blind on the truth rig (independent physics), and its bad input."""

import json

import numpy as np
import pytest

from firmware_sim.node import PiezoNode
from firmware_sim.truth_rig import truth_record
from hil.bus import BusConfig, open_bus
from hil.cli import main
from hil.diagnose import CANDIDATES, DiagnosisError, diagnose
from hil.model import DEFAULT_MODEL, load_model
from hil.recording import Recording, RecordingError, load_recording

MODEL = load_model()


def _rec(effects, seed=0, duration=12.0):
    t, u, y = truth_record(MODEL, effects, duration=duration, seed=seed)
    return Recording({"t": t, "u": u, "y": y}, {}, "truth rig")


def test_null_case_is_at_the_noise_floor():
    d = diagnose(_rec({}, seed=3), MODEL)
    assert d["verdict"] == "none" and d["effects"] == []
    assert d["how_far"]["rms_before"] < 1.3 * d["how_far"]["noise_floor"]


@pytest.mark.parametrize("effect", ["creep", "delay", "weights", "encoder_error"])
def test_hidden_effect_is_found_and_the_gap_shrinks(effect):
    d = diagnose(_rec({effect: 0.8}, seed=1), MODEL)
    assert d["verdict"] == effect, d["effects"]
    assert d["how_far"]["shrink"] > 0.5
    names = [c["effect"] for c in d["candidates"]]
    assert sorted(names) == sorted(CANDIDATES)
    for c in d["candidates"]:
        assert {"effect", "params", "rms_before", "rms_after", "shrink"} <= set(c)
        assert c["shrink"] == pytest.approx(1 - c["rms_after"] / c["rms_before"])
    assert d["where"] and {"t_start", "t_end", "rms", "regime"} <= set(d["where"][0])


def test_two_effects_at_once():
    d = diagnose(_rec({"creep": 0.7, "delay": 0.7}, seed=0), MODEL)
    assert {"creep", "delay"} <= set(d["effects"])


def test_validation_recording_is_used_for_scoring():
    train, val = _rec({"delay": 0.6}, seed=0), _rec({"delay": 0.6}, seed=4)
    d = diagnose(train, MODEL, val)
    assert d["verdict"] == "delay"
    assert d["how_far"]["held_out"] == "validation recording"


def test_creep_shows_in_dwells():
    d = diagnose(_rec({"creep": 1.0}, seed=2), MODEL)
    top = d["where"][0]["regime"]
    assert "dwell" in top or "reversal" in top or "ramp" in top
    by = d["by_regime"]
    assert by["dwell"]["rms"] > 0


def test_augmented_model_runs_in_the_simulator(tmp_path, capsys):
    t, u, y = truth_record(MODEL, {"creep": 0.8}, duration=12.0, seed=1)
    csv = tmp_path / "rig.csv"
    csv.write_text(
        "t,u,y\n"
        + "\n".join(f"{a},{b},{c}" for a, b, c in zip(t.tolist(), u.tolist(), y.tolist(), strict=True))
    )
    out, rep, aug = tmp_path / "d.json", tmp_path / "report", tmp_path / "aug.toml"
    code = main(
        [
            "diagnose",
            str(csv),
            "--model",
            "hil/data/default_model.toml",
            "--json",
            str(out),
            "--report",
            str(rep),
            "--model-out",
            str(aug),
        ]
    )
    assert code == 0
    doc = json.loads(out.read_text())
    assert doc["verdict"] == "creep" and "creep" in doc["effects"]
    model = load_model(aug)
    assert "creep" in model.effects
    assert (rep / "summary.md").read_text().startswith("# Sim-to-real diagnosis")
    for name in ("residual.png", "spectrum.png", "loops.png"):
        assert (rep / name).stat().st_size > 1000
    bus = open_bus(BusConfig("virtual", "aug-sim"))
    try:
        node = PiezoNode(model, bus, 1e-3)
        for _ in range(5):
            node.step()
    finally:
        bus.shutdown()


@pytest.mark.parametrize(
    "text, msg",
    [
        ("t,u\n0,0\n1,1\n", "missing column 'y'"),
        ("t,u,y\n0,0,0\n1,1,1\n0.5,2,2\n", "not strictly increasing"),
        ("t,u,y\n0,0,0\n1,nan,1\n2,2,2\n", "NaN"),
        ("t,u,y\n0,0,0\n1,abc,1\n", "non-numeric"),
        ("", "empty file"),
    ],
)
def test_bad_recordings_are_named(tmp_path, text, msg):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(RecordingError, match=msg) as info:
        load_recording(p)
    assert "bad.csv" in str(info.value)


def test_model_range_mismatch_is_refused(tmp_path, capsys):
    rec = _rec({}, seed=0)
    small = load_model()
    small.amplifier.v_max = 100.0
    with pytest.raises(DiagnosisError, match="outside the model's amplifier range"):
        diagnose(rec, small)
    csv = tmp_path / "r.csv"
    csv.write_text("t,u,y\n" + "\n".join(f"{i * 1e-3},{400.0},{0.0}" for i in range(300)))
    assert main(["diagnose", str(csv), "--model", str(DEFAULT_MODEL)]) == 2
    assert "outside the model's amplifier range" in capsys.readouterr().err


def test_diagnose_reads_real_data_with_warmup(real_data):
    from hil.datasets import load_dataset
    from hil.identify import identify
    from hil.model import Amplifier, Model

    model_rec = load_dataset(real_data / "dbo_piezo_Model_Vi_Do.dat")
    ident = identify(model_rec.u, model_rec.y, 4)
    m = Model(ident.thresholds, ident.weights, amplifier=Amplifier(0.0, 3.6))
    d = diagnose(load_dataset(real_data / "dbo_piezo_Test_Vi_Do_Di.dat"), m, warmup=1.0)
    assert d["verdict"] not in ("none",)
    assert d["how_far"]["rms_after"] <= d["how_far"]["rms_before"]
    assert np.isfinite(d["how_far"]["noise_floor"])


@pytest.mark.parametrize("hidden", [None, "creep"])
def test_loop_recording_over_can_is_diagnosed(tmp_path, hidden):
    """A closed-loop recording made through the loop over CAN (its sidecar says y lags u by one
    tick) against the model the simulated rig departs from."""
    import copy

    from firmware_sim.truth_rig import excitation
    from hil.experiment import Experiment, run
    from hil.hysteresis import PrandtlIshlinskii
    from hil.trajectories import Trajectory

    t, u = excitation(10.0, 1e-3, 0)
    traj = Trajectory(t, PrandtlIshlinskii(MODEL.thresholds, MODEL.weights).simulate(u), "excitation")
    rig = copy.deepcopy(MODEL)
    rig.encoder.noise = 1e-9
    if hidden:
        rig.effects = {"creep": {"gains": [1.5e-9], "taus": [0.4]}}
    res = run(
        Experiment(
            MODEL,
            traj,
            sim_model=rig,
            bus=BusConfig("virtual", f"diag-loop-{hidden}"),
            record=tmp_path / "loop.csv",
        )
    )
    rec = load_recording(res.record)
    assert rec.meta["y_lag_samples"] == 1
    d = diagnose(rec, MODEL)
    assert d["verdict"] == (hidden or "none")


def test_can_log_of_a_run_diagnoses_like_its_csv(tmp_path, capsys):
    """A lock-step run's CAN log carries the node's simulated time; the command recorded is the one
    on the wire (1 mV steps), so the exact model replays it to the noise floor."""
    csv, blf = tmp_path / "r.csv", tmp_path / "r.blf"
    assert (
        main(["run", "--duration", "1.5", "--record", str(csv), "--log", str(blf), "--channel", "diag-log"])
        == 0
    )
    log = load_recording(blf, model=MODEL)
    rec = load_recording(csv)
    assert np.allclose(np.diff(log.t), 1e-3, atol=1e-5)
    assert np.allclose(rec.u * 1000, np.round(rec.u * 1000), atol=1e-6)
    capsys.readouterr()
    for path in (csv, blf):
        assert (
            main(
                [
                    "diagnose",
                    str(path),
                    "--model",
                    str(DEFAULT_MODEL),
                    "--json",
                    "-",
                    "--model-out",
                    str(tmp_path / "aug.toml"),
                ]
            )
            == 0
        )
        assert json.loads(capsys.readouterr().out)["verdict"] == "none"

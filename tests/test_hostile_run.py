"""Issue 32, the run side: nothing a user does drives the rail. A reference is checked against the
model's input range before tick 0; a model keeps to the span it was identified from; a CSV
trajectory runs on its own time; the built-in references fit the model; the stop line names the
stop."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from hil import trajectories as T
from hil.cli import main
from hil.formats import load_recording
from hil.hysteresis import PrandtlIshlinskii
from hil.model import load_model
from hil.safety import SCALE_BAND, reach_problem, stroke

MODEL = load_model()


def _csv(path, t, y):
    rows = zip(np.asarray(t, float).tolist(), np.asarray(y, float).tolist(), strict=True)
    path.write_text("t,y_ref\n" + "".join(f"{a!r},{b!r}\n" for a, b in rows))
    return path


def _run(tmp_path, *args: str) -> int:
    return main(["run", "--record", str(tmp_path / "r.csv"), "--channel", f"hostile-{tmp_path.name}", *args])


# --------------------------------------------------------------------------- item 1


def test_a_reference_beyond_the_stroke_is_refused_before_anything_is_driven(tmp_path, capsys):
    # a CSV in um where m is meant: y_ref = 2 "m" ran 2,000 ticks at the rail, exit 0
    traj = _csv(tmp_path / "um.csv", [0.0, 1.0, 2.0], [0.0, 2.0, 0.0])
    assert _run(tmp_path, "--trajectory", str(traj)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "um.csv" in err and "y_ref 2 m" in err, err
    assert "--allow-saturation" in err and "[-250, 250] V" in err
    assert not (tmp_path / "r.csv").exists()  # refused before the bus or a file was opened


def test_allow_saturation_runs_it_and_warns(tmp_path, capsys):
    top = stroke(MODEL.thresholds, MODEL.weights, MODEL.amplifier.v_min, MODEL.amplifier.v_max)
    traj = _csv(tmp_path / "far.csv", [0.0, 0.1, 0.2], [0.0, 1.5 * top, 1.5 * top])
    assert _run(tmp_path, "--trajectory", str(traj), "--allow-saturation", "--json") == 0
    out, err = capsys.readouterr()
    assert "beyond the amplifier's" in err
    # the sidecar counts the saturated ticks as the run's own figures do (it said 0: the count
    # was taken after the recording had been closed; hostile test 2)
    said = json.loads(out)["ff_saturated"]
    assert said > 0
    assert json.loads((tmp_path / "r.json").read_text())["statistics"]["ff_saturated"] == said


def test_the_check_follows_the_inverse_not_only_the_peak():
    # within the stroke at its peak, but the falling branch of a unipolar model cannot come back to
    # 0: its inverse needs a negative voltage, and the check says so
    uni = load_model()
    uni.amplifier.v_min = 0.0
    y = PrandtlIshlinskii(uni.thresholds, uni.weights).simulate(np.array([0.0, 200.0]))[-1]
    ref = np.r_[np.linspace(0, y, 100), np.linspace(y, 0, 100)]
    assert reach_problem(MODEL, ref, 1e-3) is None
    problem = reach_problem(uni, ref, 1e-3)
    assert problem is not None and "outside [0, 250] V" in problem


# --------------------------------------------------------------------------- item 2


def _recording_0_to_3_6(tmp_path):
    """A DBO-like recording: 0 to 3.6 V, a PI output in m."""
    t = np.arange(4000) * 1e-3
    u = 1.8 * (1 - np.cos(2 * np.pi * t))  # 0 .. 3.6 V
    y = PrandtlIshlinskii([0.0, 0.9, 1.8], [2e-6, 1e-6, 0.5e-6]).simulate(u)
    p = tmp_path / "lowv.csv"
    rows = zip(t.tolist(), u.tolist(), y.tolist(), strict=True)
    p.write_text("t,u,y\n" + "".join(f"{a!r},{b!r},{c!r}\n" for a, b, c in rows))
    return p


def test_identify_records_the_span_and_run_keeps_to_it(tmp_path, capsys):
    rec = _recording_0_to_3_6(tmp_path)
    out = tmp_path / "m.toml"
    assert main(["identify", str(rec), "--n", "3", "--out", str(out)]) == 0
    model = load_model(out)
    assert model.identified_span == pytest.approx((0.0, 3.6), abs=1e-6)
    assert model.voltage_range() == pytest.approx((0.0, 3.6), abs=1e-6)
    # the default triangle fits the span: it runs, never beyond 3.6 V
    capsys.readouterr()
    assert _run(tmp_path, "--model", str(out), "--duration", "0.5", "--json") == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["ff_saturated"] == 0 and stats["clipped"] == 0
    assert load_recording(tmp_path / "r.csv").u.max() <= 3.6 + 1e-3
    # what the old default triangle asked for (200 V on that stage) is refused, naming the span
    y200 = PrandtlIshlinskii(model.thresholds, model.weights).simulate(np.array([0.0, 200.0]))[-1]
    traj = _csv(tmp_path / "high.csv", [0.0, 0.5], [0.0, y200])
    assert _run(tmp_path, "--model", str(out), "--trajectory", str(traj), "--force") == 2
    err = capsys.readouterr().err
    assert "identified_span" in err and "high.csv" in err


def test_a_range_asked_for_is_granted(tmp_path):
    rec = _recording_0_to_3_6(tmp_path)
    out = tmp_path / "m.toml"
    assert main(["identify", str(rec), "--n", "3", "--v-min", "-10", "--v-max", "10", "--out", str(out)]) == 0
    model = load_model(out)
    assert model.identified_span is None and model.voltage_range() == (-10.0, 10.0)


@pytest.mark.parametrize("span", ["[1.0]", "[3.0, 1.0]", '["a", 2]', "[0, nan]"])
def test_a_malformed_span_is_a_model_file_error(tmp_path, capsys, span):
    p = tmp_path / "bad.toml"
    text = MODEL.to_toml().replace("[amplifier]", f"identified_span = {span}\n\n[amplifier]", 1)
    p.write_text(text.replace("[hysteresis]\n", "[hysteresis]\n", 1))
    assert _run(tmp_path, "--model", str(p)) == 2
    assert "identified_span" in capsys.readouterr().err


# --------------------------------------------------------------------------- items 6, 7


def test_a_csv_trajectory_runs_its_own_duration_and_time(tmp_path, capsys):
    # 6: a 6 s CSV was cut to the default 4 s and reported completed; 7: its first t of 1 s was
    # shifted to 0 (the peak at 1 s instead of 2 s)
    traj = _csv(tmp_path / "late.csv", [1.0, 2.0, 3.0, 6.0], [0.0, 4e-6, 0.0, 0.0])
    assert _run(tmp_path, "--trajectory", str(traj), "--rate", "200", "--json") == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["ticks"] == 1200  # 6 s at 200 Hz
    rec = load_recording(tmp_path / "r.csv")
    assert rec.t[np.argmax(rec["y_ref"])] == pytest.approx(2.0)
    assert np.all(rec["y_ref"][rec.t < 1.0] == 0.0)  # held at its first value until its first t
    assert json.loads((tmp_path / "r.json").read_text())["trajectory"]["duration"] == 6.0
    # --duration still cuts it when given
    assert _run(tmp_path, "--trajectory", str(traj), "--rate", "200", "--duration", "1", "--force") == 0
    assert load_recording(tmp_path / "r.csv").t.size == 200


def test_a_trajectory_before_time_zero_is_refused(tmp_path, capsys):
    traj = _csv(tmp_path / "neg.csv", [-1.0, 1.0], [0.0, 1e-6])
    assert _run(tmp_path, "--trajectory", str(traj)) == 2
    assert "neg.csv" in capsys.readouterr().err


# --------------------------------------------------------------------------- item 13


@pytest.mark.parametrize("v_min", [-250.0, -50.0, -5.0, 0.0])
@pytest.mark.parametrize("name", list(T.BUILT_IN))
def test_the_built_in_references_fit_the_models_range(name, v_min):
    model = load_model()
    model.amplifier.v_min = v_min
    traj = T.by_name(name, model, 4.0)
    assert reach_problem(model, traj.sample(1e-3, 4.0), 1e-3) is None


def test_a_unipolar_model_runs_the_default_triangle_unsaturated(tmp_path, capsys):
    # saturated in 128 ticks, max |e| 1.4 um
    uni = tmp_path / "uni.toml"
    uni.write_text(MODEL.to_toml().replace("v_min = -250.0", "v_min = 0.0"))
    assert _run(tmp_path, "--model", str(uni), "--duration", "3", "--json") == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["ff_saturated"] == 0 and stats["clipped"] == 0
    assert stats["max_abs_error_m"] < 1e-8


def test_the_default_models_triangle_is_unchanged():
    traj = T.by_name("triangle", MODEL, 4.0)
    assert traj.y.min() == 0.0 and np.all(traj.y[::2] == 0.0)


# --------------------------------------------------------------------------- items 24, 25


def test_a_run_of_one_tick_is_refused(tmp_path, capsys):
    assert _run(tmp_path, "--trajectory", "step", "--duration", "0.001") == 2
    assert "1 tick at 1000 Hz" in capsys.readouterr().err


def test_the_stop_line_names_the_stop(tmp_path, capsys):
    assert _run(tmp_path, "--duration", "0.3", "--fault", "amp_fault_at=0.1") == 1
    err = capsys.readouterr().err
    assert "hil run: stopped: AmplifierFault: " in err, err


def test_a_stale_encoder_without_real_time_priority_suggests_it(tmp_path, capsys):
    assert _run(tmp_path, "--duration", "0.3", "--fault", "silent_at=0.1", "--realtime") == 1
    line = [x for x in capsys.readouterr().err.splitlines() if "stopped:" in x][0]
    assert "StaleEncoder: " in line and "--rt-priority" in line, line
    # in lock-step, priority is no answer
    assert _run(tmp_path, "--duration", "0.3", "--fault", "silent_at=0.1", "--force") == 1
    line = [x for x in capsys.readouterr().err.splitlines() if "stopped:" in x][0]
    assert "StaleEncoder: " in line and "--rt-priority" not in line, line


# --------------------------------------------------------------------------- item 26


def _encoder(tmp_path, name, period, interpolation):
    p = tmp_path / name
    text = MODEL.to_toml().replace("signal_period = 5e-07", f"signal_period = {period!r}")
    p.write_text(text.replace("interpolation = 4096", f"interpolation = {interpolation}"))
    return p


@pytest.mark.parametrize(
    ("period", "interpolation", "factor"),
    [(4e-6, 16384, 0.5), (0.5e-6, 1024, 0.25), (0.5e-6, 16384, 4.0), (0.25e-6, 4096, 2.0)],
)
def test_an_encoder_scale_other_than_the_nodes_stops_before_driving_further(
    tmp_path, capsys, monkeypatch, period, interpolation, factor
):
    # a node with 4 um / 16384 run by a host model of 0.5 um / 4096 ran to completed, 4.6 um off
    node = _encoder(tmp_path, "node.toml", period, interpolation)
    # a version-3 node says its encoder (NodeInfo): refused before anything is driven
    assert _run(tmp_path, "--sim-model", str(node), "--json") == 1
    stats = json.loads(capsys.readouterr().out)
    assert stats["stop_reason"].startswith("NodeMismatch: ") and stats["ticks"] == 0
    assert f"off by a factor {1 / factor:.4g}" in stats["stop_reason"]
    # a version-2 node does not: the first commands' response is what shows it
    import firmware_sim.node as node_mod

    init = node_mod.PiezoNode.__init__
    monkeypatch.setattr(
        node_mod.PiezoNode, "__init__", lambda self, *a, **k: init(self, *a, **{**k, "version": 2})
    )
    assert _run(tmp_path, "--sim-model", str(node), "--json", "--force") == 1
    stats = json.loads(capsys.readouterr().out)
    assert stats["stop_reason"].startswith("EncoderScale: ")
    assert f"moved {factor:.3g} times what the model predicts" in stats["stop_reason"]
    # seen at two checks in a row (64 and 128 ticks), within the first 0.13 s, off the rails
    assert stats["ticks"] <= 129 and stats["clipped"] == 0


@pytest.mark.parametrize("w1", [0.75, 1.4])
def test_a_model_roughly_off_is_run_not_called_a_scale(tmp_path, capsys, w1):
    # a tuning starts from a guess: the first weight 0.75 or 1.4 times the node's
    node = tmp_path / "node.toml"
    node.write_text(MODEL.to_toml().replace("weights = [3e-08", f"weights = [{3e-8 * w1!r}"))
    assert _run(tmp_path, "--sim-model", str(node), "--duration", "0.5", "--json") == 0
    assert json.loads(capsys.readouterr().out)["stop_reason"] == "completed"


EFFECTS_RIGS = {
    # hostile test 4: a strong fast creep (5.5e-8 m/V at 20 ms), host and node alike, stopped at
    # tick 129 as "moved 2.44 times what the model predicts": the prediction was the PI alone
    "creep": "[effects.creep]\ngains = [5.5e-8]\ntaus = [0.02]\n",
    "resonance": "[effects.dynamics]\nf_n = 300.0\nzeta = 0.1\ntau = 0.0\n",
    "amplifier": "",  # a 30 Hz amplifier pole, set below
}


@pytest.mark.parametrize("rig", sorted(EFFECTS_RIGS))
def test_the_scale_check_predicts_with_the_models_own_effects(tmp_path, capsys, rig, version_2_node):
    text = MODEL.to_toml()
    if rig == "amplifier":
        text = text.replace("bandwidth = 0.0", "bandwidth = 30.0")
    model = tmp_path / "m.toml"
    model.write_text(text + "\n" + EFFECTS_RIGS[rig])
    args = ["--model", str(model), "--sim-model", str(model), "--duration", "0.5", "--json"]
    assert _run(tmp_path, *args) == 0
    assert json.loads(capsys.readouterr().out)["stop_reason"] == "completed"
    # ... and a wrong scale is still one: the node's encoder 4 times finer than the host's
    node = tmp_path / "node.toml"
    node.write_text(
        (text + "\n" + EFFECTS_RIGS[rig]).replace("interpolation = 4096", "interpolation = 16384")
    )
    assert _run(tmp_path, "--model", str(model), "--sim-model", str(node), "--json", "--force") == 1
    assert json.loads(capsys.readouterr().out)["stop_reason"].startswith(
        "EncoderScale: the position moved 4 "
    )


# ----------------------------------------------------------- items 18 (in test_monitor), 19, 20, 23


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["tune", "hysteresis", "--grow-to", "8"], "--grow-to needs --target-rms"),
        (["tune", "hysteresis", "--target-rms", "1e-9"], "--target-rms needs --grow-to"),
        (["tune", "spring", "--n", "4"], "--n is an option of hil tune hysteresis"),
        (["tune", "spring", "--grow-to", "8", "--target-rms", "1e-9"], "--grow-to is an option of"),
        (["tune", "hysteresis", "--amplitude", "1e-6"], "--amplitude is an option of hil tune spring"),
    ],
)
def test_a_tuning_option_that_would_do_nothing_is_refused(tmp_path, capsys, argv, says):
    assert main([*argv, "--out", str(tmp_path / "t"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert says in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "t").exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["diagnose", "rec.csv", "--model-out", "-"],
        ["run", "--record", "-"],
        ["identify", "rec.csv", "--out", "-"],
        ["tune", "spring", "--out", "-"],
    ],
)
def test_a_dash_is_stdout_never_a_file_named_dash(tmp_path, monkeypatch, capsys, argv):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert "'-' means stdout" in capsys.readouterr().err
    assert not (tmp_path / "-").exists()


def test_the_demo_does_not_take_a_tuning_folder_for_its_own(tmp_path, capsys):
    from hil.files import check_outputs, claim_folder

    tuning = claim_folder(tmp_path / "tuning")  # as hil tune marks it
    (tuning / "tuned_model.toml").write_text("x")
    assert main(["demo", "--out", str(tuning)]) == 2
    assert "--out" in capsys.readouterr().err and (tuning / "tuned_model.toml").read_text() == "x"
    own = claim_folder(tmp_path / "demo", owner="demo")  # as hil demo marks it
    (own / "fig.png").write_bytes(b"png")
    check_outputs({"--out": own}, folders=("--out",), scratch=("--out",), owner="demo")  # its own: fine


def test_feedback_alone_or_a_tuning_does_not_judge_the_scale(tmp_path, capsys, version_2_node):
    # an identification run (feedback only) or a tuning trusts no weights: no scale is judged
    node = _encoder(tmp_path, "node.toml", 4e-6, 16384)
    # (the rig's encoder reads half the motion, so feedback alone drives it to the rail: asked for)
    argv = ["--sim-model", str(node), "--no-ff", "--duration", "0.5", "--allow-saturation", "--json"]
    assert _run(tmp_path, *argv) == 0
    assert json.loads(capsys.readouterr().out)["stop_reason"] == "completed"


def test_one_glitch_is_not_called_a_scale_a_lasting_factor_is():
    # a burst of late answers on a loaded machine made one check read 0.3 and stopped a good run
    # (the conformance node at 2 kHz): the factor must be seen again at twice the ticks
    from hil.errors import EncoderScale
    from hil.safety import ScaleCheck

    pi = PrandtlIshlinskii(MODEL.thresholds, MODEL.weights)
    u = np.linspace(0.0, 150.0, 300)
    y = np.r_[0.0, pi.simulate(u)][: u.size]
    fresh = np.ones(u.size, bool)
    sc = ScaleCheck(MODEL.thresholds, MODEL.weights, MODEL.encoder.resolution, 11e-6, 1e-3, last=256)
    glitch = y.copy()
    glitch[1:129] *= 0.3  # the first 128 answers read 0.3 times the motion, the rest right
    assert sc.at(128, u, glitch, fresh) == 256 and sc.suspect == pytest.approx(0.3)
    assert sc.at(256, u, y, fresh) > 256 and SCALE_BAND[0] <= sc.factor <= SCALE_BAND[1]
    sc = ScaleCheck(MODEL.thresholds, MODEL.weights, MODEL.encoder.resolution, 11e-6, 1e-3, last=256)
    assert sc.at(128, u, 0.3 * y, fresh) == 256
    with pytest.raises(EncoderScale, match="moved 0.3 times"):
        sc.at(256, u, 0.3 * y, fresh)


def test_a_window_of_stale_answers_is_not_judged_the_next_fresh_one_is():
    # a node process stalled at the start of a run (hundreds of stale answers at 2 kHz) was judged
    # on the few fresh ones at 512 ticks, 0.53, and a good run stopped as EncoderScale
    from hil.safety import ScaleCheck

    pi = PrandtlIshlinskii(MODEL.thresholds, MODEL.weights)
    u = np.linspace(0.0, 150.0, 600)
    y = np.r_[0.0, pi.simulate(u)][: u.size]
    fresh = np.ones(u.size, bool)
    fresh[20:60] = False  # stale: the position held
    held = y.copy()
    held[20:60] = 0.3 * y[20:60]
    sc = ScaleCheck(MODEL.thresholds, MODEL.weights, MODEL.encoder.resolution, 11e-6, 1e-3, last=512)
    assert sc.at(128, u, held, fresh) == 256 and sc.factor is None  # 69 % fresh: not judged
    assert sc.at(256, u, held, fresh) == 512 and sc.factor is None  # 84 %: still not
    assert sc.at(512, u, held, fresh) > 512 and sc.factor == pytest.approx(1.0, abs=1e-9)  # 92 %


def test_the_scale_check_holds_the_command_over_missed_ticks():
    # in real time a missed tick sends nothing: the actuator holds the last command (not 0 V), and
    # the prediction must too, or a busy machine reads as a wrong scale
    from hil.safety import ScaleCheck

    pi = PrandtlIshlinskii(MODEL.thresholds, MODEL.weights)
    u = np.r_[np.linspace(0.0, 100.0, 40), np.full(160, 100.0)]
    executed = np.ones(u.size, bool)
    executed[40:120:2] = False
    y = np.r_[0.0, pi.simulate(u)][: u.size]  # y[k] answers u[k-1]
    sc = ScaleCheck(MODEL.thresholds, MODEL.weights, MODEL.encoder.resolution, 11e-6, 1e-3)
    assert sc.at(128, np.where(executed, u, 0.0), y, executed, executed) > 1024  # judged, done
    assert sc.factor == pytest.approx(1.0, abs=1e-9)


def test_one_side_asked_for_is_granted_the_other_keeps_to_the_data(tmp_path):
    rec = _recording_0_to_3_6(tmp_path)
    out = tmp_path / "m.toml"
    assert main(["identify", str(rec), "--n", "3", "--v-max", "10", "--out", str(out)]) == 0
    assert load_model(out).identified_span == pytest.approx((0.0, 10.0), abs=1e-6)


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_a_full_disk_at_the_recordings_header_names_the_file(tmp_path, capsys):
    # hostile test 15: "error: No space left on device", naming no file
    assert main(["run", "--duration", "0.2", "--record", "/dev/full", "--force"]) == 2
    assert "/dev/full: No space left on device" in capsys.readouterr().err


def test_the_error_figures_leave_the_demag_prefix_out(tmp_path, capsys):
    """``--demag N`` runs a decaying sine before the trajectory: it is recorded, but the run's
    max |e| and rms are the trajectory's (they were the sine's, feedback only: tens of nm), and
    the summary says so."""
    rec = tmp_path / "d.csv"
    argv = ["run", "--duration", "0.5", "--no-ff", "--demag", "4", "--record", str(rec), "--json"]
    assert main(argv) == 0
    stats = json.loads(capsys.readouterr().out)
    r = load_recording(rec)
    e, fresh = r.columns["e"], r.columns["fresh"] > 0
    k = stats["scored_from_tick"]
    assert k == 200  # 4 cycles of 50 ms at 1 kHz
    assert r.t.size == 700
    after = e[k:][fresh[k:]]
    assert stats["max_abs_error_m"] == pytest.approx(float(np.max(np.abs(after))))
    assert stats["rms_error_m"] == pytest.approx(float(np.sqrt(np.mean(after**2))))
    assert float(np.max(np.abs(e[:k]))) > 2 * stats["max_abs_error_m"]  # the prefix's is not it
    assert main(argv[:-1] + ["--force"]) == 0
    assert "after the --demag prefix (0.2 s)" in capsys.readouterr().out


def test_a_loop_rate_that_cannot_run_the_models_resonance_is_refused(tmp_path, capsys):
    """A 300 Hz mode is fine in a 1 kHz model file, but ``--rate 500`` puts it above the loop's
    Nyquist frequency, where the simulator and the feedforward ran without it, silently."""
    m = load_model()
    m.effects = {"dynamics": {"f_n": 300.0, "zeta": 0.1}}
    p = m.save(tmp_path / "mode.toml")
    argv = ["run", "--model", str(p), "--duration", "0.2", "--record", str(tmp_path / "r.csv")]
    assert main([*argv, "--rate", "500"]) == 2
    err = capsys.readouterr().err
    assert "f_n = 300 Hz" in err and "the run's 500 Hz" in err
    assert main([*argv, "--rate", "2000", "--force"]) == 0


# --------------------------------------------------------------------------- a hostile user, 2026-12-25


def _model_file(tmp_path, name, old, new):
    p = tmp_path / name
    text = MODEL.to_toml()
    assert old in text, old
    p.write_text(text.replace(old, new))
    return p


def test_a_node_of_a_narrower_range_rejecting_set_points_stops_the_run_naming_it(tmp_path, capsys):
    # the node's amplifier goes to 100 V, the host's model to 250 V: the node rejected every set-point
    # above 100 V (OUT_OF_RANGE, held its last voltage), the feedback wound up to 250 V, and the stop
    # named its watchdog
    node = _model_file(tmp_path, "node.toml", "v_max = 250.0", "v_max = 100.0")
    assert _run(tmp_path, "--sim-model", str(node), "--duration", "1", "--json") == 1
    stats = json.loads(capsys.readouterr().out)
    assert stats["stop_reason"].startswith("CommandsRejected: "), stats["stop_reason"]
    assert "OUT_OF_RANGE" in stats["stop_reason"] and "v_min, v_max" in stats["stop_reason"]
    rec = load_recording(tmp_path / "r.csv")
    # stopped within a status cycle or two of the first set-point above the node's range
    first = int(np.argmax(rec.u > 100.0))
    assert rec.u.size - first <= 25, (rec.u.size, first)


def test_an_encoder_too_coarse_for_the_stroke_is_refused(tmp_path, capsys):
    # 0.5 m / 4096 is 122 um a count for a stroke of 8.3 um: y read 0 on every tick, the loop sat at
    # +250 V for 877 of 1000 ticks, exit 0, the warning blaming the trajectory
    model = _model_file(tmp_path, "m.toml", "signal_period = 5e-07", "signal_period = 0.5")
    assert _run(tmp_path, "--model", str(model), "--duration", "1") == 2
    err = capsys.readouterr().err
    assert "[encoder] a count is 0.000122 m" in err and "fewer than 100" in err, err
    assert not (tmp_path / "r.csv").exists()


def test_a_pi_controller_without_gains_is_refused(tmp_path, capsys):
    model = _model_file(tmp_path, "m.toml", "[controller]\n", '[controller]\nkind = "pi"\n')
    model.write_text(model.read_text().replace('kind = "lowpass"\n', ""))
    assert _run(tmp_path, "--model", str(model), "--duration", "0.2") == 2
    assert "kp = ki = 0 is no feedback" in capsys.readouterr().err


def test_tuning_from_start_weights_of_metres_per_volt_is_refused(tmp_path, capsys):
    # --start 1,1,1,1 ran 472 experiments with references of 31 m and wrote weights of 1e-4 m/V
    assert (
        main(["tune", "hysteresis", "--no-progress", "--start", "1,1,1,1", "--out", str(tmp_path / "t")]) == 2
    )
    err = capsys.readouterr().err
    assert "start weights" in err and "beyond any piezo actuator" in err, err
    assert main(["tune", "hysteresis", "--no-progress", "--hold", "1e9", "--out", str(tmp_path / "u")]) == 2
    assert "more than one run may have" in capsys.readouterr().err


def test_learning_against_the_rail_says_so(tmp_path, capsys):
    # a rig half as stiff as the model: the command sits at 250 V for a third of every iteration,
    # and hil learn said only "rms 940.67 nm -> 928.89 nm"
    weak = _model_file(
        tmp_path,
        "weak.toml",
        "weights = [3e-08, 1.2e-08, 8e-09, 5e-09]",
        "weights = [1.5e-08, 6e-09, 4e-09, 2.5e-09]",
    )
    # now the first iteration is stopped there: the command held at the rail, on a reference the
    # model reaches, is a loop out of control (``Saturated``, at 0 V and disabled)
    args = ["learn", "--sim-model", str(weak), "--iterations", "2", "--duration", "1", "--no-progress"]
    assert main([*args, "--out", str(tmp_path / "l")]) == 1
    err = capsys.readouterr().err
    assert "Saturated: the command was at the amplifier's limits" in err and "weaker than its model" in err, (
        err
    )


def test_the_sample_that_trips_the_error_bound_is_the_recordings_last_row(tmp_path, capsys, version_2_node):
    # a host that reads the encoder 100 times coarser than the node's: ErrorBound, and the recording
    # ended the tick before, normal to look at
    model = _model_file(tmp_path, "m.toml", "signal_period = 5e-07", "signal_period = 5e-05")
    assert (
        _run(tmp_path, "--model", str(model), "--sim-model", MODEL.source, "--duration", "1", "--json") == 1
    )
    stats = json.loads(capsys.readouterr().out)
    assert stats["stop_reason"].startswith("ErrorBound: ")
    rec = load_recording(tmp_path / "r.csv")
    assert abs(rec["e"][-1]) > 1e-5 and rec.u[-1] == 0.0  # the tripping sample, then 0 V


def test_a_recording_without_a_measured_sample_is_refused_by_name(tmp_path, capsys):
    assert _run(tmp_path, "--duration", "1") == 0
    capsys.readouterr()
    src = tmp_path / "r.csv"
    lines = src.read_text().splitlines()
    i = lines[0].split(",").index("fresh")
    rows = [",".join(c if j != i else "0.0" for j, c in enumerate(r.split(","))) for r in lines[1:]]
    stale = tmp_path / "stale.csv"
    stale.write_text("\n".join([lines[0], *rows]) + "\n")
    assert main(["identify", str(stale)]) == 2
    assert "0 of 1000 samples measured" in capsys.readouterr().err
    assert main(["diagnose", str(stale), "--model", MODEL.source]) == 2
    assert "samples measured (its fresh column" in capsys.readouterr().err


def test_a_hop_limit_that_is_no_number_is_bad_input_naming_it(tmp_path, capsys):
    args = ["--interface", "udp_multicast", "--channel", "239.74.9.9", "--bus-option", "hop_limit=-1"]
    rc = _run(tmp_path, *args, "--duration", "0.2")
    assert rc == 2
    assert "hop_limit -1" in capsys.readouterr().err


def test_a_loop_slower_than_the_nodes_watchdog_allows_is_refused(tmp_path, capsys):
    # --rate 10 ran on the in-process node and faulted (WATCHDOG) on a node in another process;
    # CyclePeriod saturated at 65.5 ms for --rate 1
    assert _run(tmp_path, "--rate", "10", "--duration", "1") == 2
    assert "at least 40 Hz" in capsys.readouterr().err
    assert main(["sim", "--rate", "10", "--duration", "0.1"]) == 2
    assert "at least 40 Hz" in capsys.readouterr().err
    slow = tmp_path / "slow.toml"
    slow.write_text(MODEL.to_toml().replace("rate = 1000.0", "rate = 10.0"))
    assert _run(tmp_path, "--model", str(slow), "--duration", "1", "--force") == 2
    assert "40 <= rate" in capsys.readouterr().err


def test_a_spring_step_the_encoder_hardly_sees_is_refused(tmp_path, capsys):
    # --amplitude 1e-12: 400 experiments, then "c: 0.0", exit 0
    assert (
        main(["tune", "spring", "--no-progress", "--amplitude", "1e-12", "--out", str(tmp_path / "s")]) == 2
    )
    assert "0.00819 encoder counts" in capsys.readouterr().err


def test_a_tuning_whose_search_did_not_converge_says_so_and_fails(tmp_path, capsys, monkeypatch):
    """The search's own warning (the error never grew again: no best value was passed) was a
    Python UserWarning with a source line, and the command exited 0 with the best value seen as a
    tuned model. Here the tuning is a real search whose error falls at every step."""
    import types

    import hil.tuning as tuning
    from hil.searches import manual_search

    def never_grows(runner, **kw):
        c = manual_search(lambda v: 1.0 / (1.0 + v), 1.0, 1.0, lower=-math.inf, limit=5)
        return types.SimpleNamespace(
            c=c, experiments=5, mode="manual", model_file=None, plot=None, dropped_effects=[]
        )

    monkeypatch.setattr(tuning, "tune_spring", never_grows)
    assert main(["tune", "spring", "--no-progress", "--out", str(tmp_path / "s"), "--json"]) == 1
    cap = capsys.readouterr()
    assert json.loads(cap.out)["converged"] is False
    assert "hil tune: warning: the error did not grow again within 5 experiments" in cap.err
    assert "hil tune: stopped: the search did not converge" in cap.err and "UserWarning" not in cap.err

"""A stage of several axes on one bus (issue 35): the model file of axes, node ids, one loop for
all axes, coupling and its compensation, any axis's stop stopping all, the NodeInfo checks."""

from __future__ import annotations

import json
import math
from pathlib import Path

import can
import numpy as np
import pytest

import hil
from firmware_sim.faults import FaultConfig
from hil.bus import Demux
from hil.cli import main
from hil.errors import BadInput, ModelFileError, NodeMismatch, ProtocolMismatch
from hil.experiment import Experiment, run
from hil.formats import load_recording
from hil.model import load_model
from hil.protocol import Codec, Frame
from hil.scans import lissajous, raster
from hil.stage import load_stage, stage_from_dict
from hil.stage_loop import check_bus_load, stage_frames_per_s
from hil.stage_run import StageRun, run_stage
from hil.trajectories import by_name

XY = load_stage(Path(hil.__file__).parent / "data" / "xy_stage.toml")


def _axis_doc(**over):
    m = load_model()
    doc = {
        "hysteresis": {"thresholds": m.thresholds, "weights": m.weights},
        "amplifier": {"v_min": -250.0, "v_max": 250.0},
        "encoder": {"signal_period": 0.5e-6, "interpolation": 4096},
    }
    doc.update(over)
    return doc


def _spans(stage, duration=2.0):
    tri = by_name("triangle", stage.axes["x"], duration)
    return (float(tri.y.min()), float(tri.y.max()))


def test_a_file_of_axes_reads_as_a_stage_and_a_file_without_is_one_axis():
    assert XY.names == ["x", "y"] and XY.node_ids == {"x": 0, "y": 1}
    assert XY.coupling[0, 1] == 0.02 and XY.coupling[1, 0] == 0.02
    assert np.allclose(XY.decoupling() @ (np.eye(2) + XY.coupling), np.eye(2))
    one = stage_from_dict(_axis_doc(), "one.toml")
    assert one.names == ["x"] and one.node_ids == {"x": 0} and not one.coupling.any()


@pytest.mark.parametrize(
    ("doc", "words"),
    [
        ({"axis": {"x": _axis_doc(), "w": _axis_doc()}}, "unknown axis [axis.w]"),
        ({"axis": {"x": _axis_doc(), "y": {**_axis_doc(), "node_id": 0}}}, "node_id 0 is another axis's"),
        ({"axis": {"x": {**_axis_doc(), "node_id": 7}}}, "node_id must be 0 to 3"),
        ({"axis": {"x": _axis_doc(), "y": _axis_doc()}, "coupling": {"matrix": [[0, 0.02]]}}, "2 x 2"),
        (
            {"axis": {"x": _axis_doc(), "y": _axis_doc()}, "coupling": {"matrix": [[1, 0], [0, 1]]}},
            "diagonal",
        ),
        ({"axis": {"x": _axis_doc(), "y": _axis_doc()}, "coupling": {"matrix": [[0, 0.5], [0, 0]]}}, "0.5"),
        (
            {"axis": {"x": _axis_doc(), "y": _axis_doc()}, "coupling": {"matrix": [[0, math.nan], [0, 0]]}},
            "finite",
        ),
        ({"axis": {"x": _axis_doc()}, "hysteresis": {}}, "[axis.NAME] and [coupling] only"),
        ({"coupling": {"matrix": [[0]]}, **_axis_doc()}, "needs axes"),
        ({"axis": {"x": {**_axis_doc(), "amplifier": {"v_min": 1.0, "v_max": 0.0}}}}, "[axis.x]"),
    ],
)
def test_a_wrong_file_of_axes_is_refused_naming_the_problem(doc, words):
    with pytest.raises(ModelFileError) as info:
        stage_from_dict(doc, "stage.toml")
    assert words in str(info.value), str(info.value)


def test_a_command_of_one_axis_refuses_a_file_of_axes_naming_them(tmp_path):
    with pytest.raises(ModelFileError, match=r"several axes \(x, y\)"):
        load_model(XY.source)


def test_the_demux_hands_each_port_the_frames_of_its_ids_only():
    bus = can.Bus(interface="virtual", channel="demux-test")
    peer = can.Bus(interface="virtual", channel="demux-test")
    try:
        d = Demux(bus)
        a, b = d.port([0x101, 0x102]), d.port([0x121, 0x122])
        for fid in (0x122, 0x101, 0x121, 0x102):
            peer.send(Frame(arbitration_id=fid, data=bytes(8), is_extended_id=False))
        got_b = [m.arbitration_id for m in iter(lambda: b.recv(0.05), None)]
        got_a = [m.arbitration_id for m in iter(lambda: a.recv(0.0), None)]
        assert got_b == [0x122, 0x121] and got_a == [0x101, 0x102]
    finally:
        bus.shutdown()
        peer.shutdown()


def test_coupling_compensated_in_the_feedforward_tracks_as_the_axes_alone():
    """A raster on the XY stage with 2 % coupling: without its inverse in the feedforward each
    axis's error is many times what the axes alone leave; with it, within 1.5x of that."""
    span = _spans(XY)
    tx, ty = raster(span, span, line_time=0.5, duration=2.0)
    trajs = {"x": tx, "y": ty}
    with_inv = run_stage(StageRun(XY, trajs, duration=2.0))
    without = run_stage(StageRun(XY, trajs, duration=2.0, decouple=False))
    free = XY.without_coupling()
    alone = run_stage(StageRun(free, trajs, duration=2.0, sim_stage=free))
    for ax in ("x", "y"):
        r_in, r_out, r_alone = (r.stats.axes[ax]["rms_error_m"] for r in (with_inv, without, alone))
        assert r_out > 5 * r_alone, (ax, r_out, r_alone)
        assert r_in < 1.5 * r_alone + 0.05e-9, (ax, r_in, r_alone)
    assert with_inv.stats.ticks == 2000 and with_inv.stats.stop_reason == "completed"


def test_each_axis_is_recorded_in_the_one_axis_format(tmp_path):
    span = _spans(XY)
    tx, ty = lissajous(span, span, 1.0, 1.0, 1.0)
    res = run_stage(StageRun(XY, {"x": tx, "y": ty}, duration=1.0, record=tmp_path / "c.csv"))
    assert set(res.records) == {"x", "y"}
    for ax, path in res.records.items():
        assert path.name == f"c_{ax}.csv"
        rec = load_recording(path)
        assert rec.y.size == 1000 and np.all(np.isfinite(rec.u))
        side = json.loads(path.with_suffix(".json").read_text())
        assert side["axis"] == ax and side["node_id"] == XY.node_ids[ax] and side["coupling_compensated"]
        assert side["statistics"]["stop_reason"] == "completed"
        assert side["statistics"]["axes"][ax]["rms_error_m"] == res.stats.axes[ax]["rms_error_m"]


def test_one_axis_stopping_stops_every_axis_at_0_V_and_names_it():
    """The y node goes silent at 0.3 s: the run stops as StaleEncoder naming axis y, and both
    nodes are left disabled at 0 V."""
    span = _spans(XY)
    tx, ty = raster(span, span, line_time=0.5, duration=1.0)
    res = run_stage(
        StageRun(XY, {"x": tx, "y": ty}, duration=1.0, faults={"y": FaultConfig(silent_at=0.3)}),
        raise_errors=False,
    )
    assert type(res.error).__name__ == "StaleEncoder" and "axis y" in str(res.error)
    assert res.stats.stop_reason.startswith("StaleEncoder: axis y")
    assert 250 < res.stats.ticks < 400
    for node in res.nodes:
        assert node.state == 0 and node.v_out == 0.0, (node.axis, node.state, node.v_out)


def test_a_node_whose_encoder_differs_from_the_model_is_refused_before_driving():
    """The y node's encoder is 0.25 um / 4096 (its NodeInfo says so), the host's file 0.5 um: refused
    as NodeMismatch naming the axis and both scales; no node was ever enabled."""
    doc = {
        "axis": {
            "x": _axis_doc(),
            "y": {**_axis_doc(), "encoder": {"signal_period": 0.25e-6, "interpolation": 4096}},
        }
    }
    rig = stage_from_dict(doc, "rig.toml")
    tri = by_name("triangle", XY.axes["x"], 0.5)
    res = run_stage(StageRun(XY, {"x": tri, "y": tri}, duration=0.5, sim_stage=rig), raise_errors=False)
    assert isinstance(res.error, NodeMismatch), res.error
    msg = str(res.error)
    assert "axis y (node 1)" in msg and "6.1035e-11" in msg and "1.2207e-10" in msg
    assert res.stats.ticks == 0
    assert all(n.state == 0 and n.v_out == 0.0 for n in res.nodes)


def test_a_version_2_node_runs_one_axis_and_is_refused_in_a_stage(monkeypatch):
    import firmware_sim.node as node_mod

    tri = by_name("triangle", XY.axes["x"], 0.5)
    res = run_stage(StageRun(XY, {"x": tri, "y": tri}, duration=0.5, sim_version=2), raise_errors=False)
    assert isinstance(res.error, ProtocolMismatch) and "protocol version 2" in str(res.error)
    assert res.stats.ticks == 0
    init = node_mod.PiezoNode.__init__

    def version_2(self, *a, **k):
        init(self, *a, **{**k, "version": 2})

    monkeypatch.setattr(node_mod.PiezoNode, "__init__", version_2)
    one = run(Experiment(load_model(), tri, duration=0.5))
    assert one.stats.stop_reason == "completed" and one.node.layout_id == 39635


def test_a_single_axis_host_refuses_a_version_3_node_of_another_encoder():
    """The single-axis loop too: the simulated node's NodeInfo says 0.25 um / 4096, the host's
    model 0.5 um / 4096: refused before tick 0 (it would have driven the stage at half scale)."""
    host = load_model()
    rig = load_model()
    rig.encoder.signal_period = 0.25e-6
    tri = by_name("triangle", host, 0.5)
    res = run(Experiment(host, tri, duration=0.5, sim_model=rig), raise_errors=False)
    assert isinstance(res.error, NodeMismatch) and "m per count" in str(res.error)
    assert res.stats.ticks == 0


def test_the_bus_load_of_a_stage_is_checked_against_the_bit_rate():
    assert stage_frames_per_s(3, 1000.0) == pytest.approx(3 * 2220.0)
    check_bus_load(3, 1000.0, 1e6)  # 3 axes at 1 kHz fit a 1 Mbit/s bus (74 %)
    with pytest.raises(BadInput, match="at most 1 axis fits; lower the rate or raise --bitrate"):
        check_bus_load(3, 1000.0, 500e3)
    # at classic CAN's top bit rate there is none to raise to (the message said to)
    with pytest.raises(BadInput, match="lower the rate .classic CAN's 1 Mbit/s is the most there is"):
        check_bus_load(4, 2000.0, 1e6)


def test_hil_run_on_a_stage_file(tmp_path, capsys):
    rec = tmp_path / "r.csv"
    rc = main(
        ["run", "--model", XY.source, "--trajectory", "raster", "--duration", "1", "--record", str(rec)]
    )
    out = capsys.readouterr().out
    assert rc == 0 and "of 2 axes" in out and "coupling compensated" in out
    assert (tmp_path / "r_x.csv").exists() and (tmp_path / "r_y.csv").exists()
    assert main(["run", "--model", XY.source, "--demag", "3", "--record", str(tmp_path / "d.csv")]) == 2
    assert "--demag: not available for a stage" in capsys.readouterr().err
    assert main(["run", "--trajectory", "raster", "--record", str(tmp_path / "e.csv")]) == 2
    assert "a path of two axes" in capsys.readouterr().err
    # an existing axis recording is not overwritten without --force
    assert main(["run", "--model", XY.source, "--duration", "1", "--record", str(rec)]) == 2
    assert "--force" in capsys.readouterr().err


def test_node_ids_of_the_simulator_are_checked_by_the_host():
    """A node set to id 1 answering on node 0's identifiers would be two nodes set to one id: its
    NodeInfo says 1 where the identifiers say 0, refused by name."""
    from hil.node_link import NodeLink

    codec = Codec()
    link = NodeLink(None, type("C", (), {"dt": 1e-3})(), codec, bus_name="test")  # type: ignore[arg-type]
    enc = codec.fast_encoder("NodeInfo")
    dec = codec.fast_decoder("NodeInfo")
    with pytest.raises(NodeMismatch, match="says it is node 1"):
        link._check_info(dec(enc(NodeId=1, Axis=0, MetresPerCount=1.2207e-10, Counter=0)))
    link.axis = "y"
    with pytest.raises(NodeMismatch, match="drives axis x"):
        link._check_info(dec(enc(NodeId=0, Axis=0, MetresPerCount=1.2207e-10, Counter=0)))


def test_a_raster_steps_y_between_lines_while_x_rests_and_a_circle_starts_without_a_jump():
    tx, ty = raster((0.0, 1e-6), (0.0, 2e-6), line_time=0.5, duration=2.0)
    dt = 1e-3
    x, y = tx.sample(dt, 2.0), ty.sample(dt, 2.0)
    moving_y = np.abs(np.diff(y)) > 1e-15
    assert np.all(np.abs(np.diff(x))[moving_y] < 1e-12)  # y moves only while x rests at a line end
    assert y.min() == 0.0 and np.isclose(y.max(), 2e-6) and np.isclose(x.max(), 1e-6)
    assert len(np.unique(np.round(y[np.abs(np.gradient(y)) == 0], 12))) == 4  # 4 lines, 4 levels
    cx, cy = lissajous((0.0, 1e-6), (0.0, 1e-6), 1.0, 1.0, 2.0)
    px, py = cx.sample(dt, 2.0), cy.sample(dt, 2.0)
    assert px[0] == 0.0 and py[0] == 0.0  # from rest at the spans' low ends
    assert np.max(np.abs(np.diff(px))) < 1e-8 and np.max(np.abs(np.diff(py))) < 1e-8  # no jump
    r = np.hypot(px[500:] - 0.5e-6, py[500:] - 0.5e-6)
    assert np.allclose(r, 0.5e-6, rtol=1e-3)  # then a circle


def test_the_coupling_is_identified_from_one_runs_recordings(tmp_path, capsys):
    """A raster run on the XY stage (2 % each way), with and without the coupling's inverse in the
    feedforward: row by row the fit finds 2 % within 5 %; an uncoupled stage gives 0 within 0.1 %;
    the command writes the stage with the matrix found."""
    from hil.coupling import identify_coupling

    span = _spans(XY, 4.0)
    tx, ty = raster(span, span, line_time=0.5, duration=4.0)
    for dec in (False, True):
        res = run_stage(
            StageRun(XY, {"x": tx, "y": ty}, duration=4.0, record=tmp_path / f"r{dec}.csv", decouple=dec)
        )
        c = identify_coupling(XY, {a: load_recording(p) for a, p in res.records.items()})
        assert np.allclose(c, XY.coupling, rtol=0.05, atol=0), (dec, c)
    free = XY.without_coupling()
    res = run_stage(
        StageRun(free, {"x": tx, "y": ty}, duration=4.0, sim_stage=free, record=tmp_path / "f.csv")
    )
    c = identify_coupling(free, {a: load_recording(p) for a, p in res.records.items()})
    assert np.max(np.abs(c)) < 1e-3, c
    out = tmp_path / "found.toml"
    assert main(["identify", "--stage", XY.source, str(tmp_path / "rFalse.csv"), "--out", str(out)]) == 0
    assert "x: y +2.0" in capsys.readouterr().out
    assert np.allclose(load_stage(out).coupling, XY.coupling, rtol=0.05)


def test_axes_driven_alike_have_no_identifiable_coupling(tmp_path):
    from hil.coupling import identify_coupling

    tri = by_name("triangle", XY.axes["x"], 1.0)
    res = run_stage(StageRun(XY, {"x": tri, "y": tri}, duration=1.0, record=tmp_path / "same.csv"))
    with pytest.raises(BadInput, match="driven alike"):
        identify_coupling(XY, {a: load_recording(p) for a, p in res.records.items()})


def test_hil_plot_draws_the_path_of_two_axes(tmp_path, capsys):
    span = _spans(XY)
    tx, ty = lissajous(span, span, 1.0, 1.0, 1.0)
    res = run_stage(StageRun(XY, {"x": tx, "y": ty}, duration=1.0, record=tmp_path / "c.csv"))
    png = tmp_path / "xy.png"
    assert main(["plot", "--xy", str(res.records["x"]), str(res.records["y"]), "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    assert "the path of c_x.csv and c_y.csv" in capsys.readouterr().out
    assert main(["plot", "--xy", str(res.records["x"]), "--out", str(tmp_path / "one.png")]) == 2
    assert "two recordings of one run" in capsys.readouterr().err


def test_hil_monitor_watches_one_axis_of_a_stage_by_its_node_id():
    """A stage run in real time on the virtual bus publishes each axis's LoopStatus at its node's
    ids; a monitor of node 1 sees node 1's frames and axis y's reference, node 0's as other ids."""
    import threading

    from hil.bus import BusConfig
    from hil.monitor import Monitor, watch

    span = _spans(XY)
    tx, ty = raster(span, span, line_time=0.5, duration=1.0)
    bus = can.Bus(interface="virtual", channel="stage-monitor")
    mon = Monitor(codec=Codec().for_node(1), resolution=XY.axes["y"].encoder.resolution)
    snaps: list = []
    th = threading.Thread(
        target=lambda: snaps.append(watch(bus, mon, lambda s: None, duration=2.5, once=True))
    )
    th.start()
    try:
        res = run_stage(
            StageRun(
                XY, {"x": tx, "y": ty}, duration=1.0, bus=BusConfig("virtual", "stage-monitor"), realtime=True
            )
        )
    finally:
        th.join(5)
        bus.shutdown()
    assert res.stats.stop_reason == "completed"
    snap = snaps[0]
    assert snap["node"]["protocol_version"] == 3 and snap["node"]["layout_id_ok"]
    assert snap["unknown_frames"] > 1000  # node 0's frames and commands: another node's
    ref = snap["loop"]["reference_m"]
    assert ref is not None and 0.0 <= ref <= span[1] + 1e-9, snap["loop"]


def test_procedure_2_tunes_every_axis_in_the_same_experiments(tmp_path, capsys):
    """The XY stage (2 % coupling, compensated in the feedforward) from 3x the weights: each axis
    ends within 2 % of its actuator's weights, both axes' experiments are the same stage
    experiments (as many as one axis needs, not two axes' worth), and the tuned stage runs."""
    from hil.stage_tuning import tune_stage
    from hil.tuning import Runner, tune_hysteresis

    found = tune_stage(XY, tmp_path / "t", mode="auto")
    truth = np.asarray(XY.axes["x"].weights)
    for ax, r in found.results.items():
        assert np.allclose(r.weights, truth, rtol=0.02), (ax, r.weights)
        assert r.experiments == found.experiments
    one = tune_hysteresis(Runner(XY.axes["x"], tmp_path / "one", progress=False), mode="auto")
    assert found.experiments < 1.5 * one.experiments  # two axes tuned together, not one after the other
    tuned = load_stage(found.stage_file)
    assert np.allclose(tuned.coupling, XY.coupling) and tuned.node_ids == XY.node_ids
    span = _spans(XY)
    tx, ty = raster(span, span, line_time=0.5, duration=2.0)
    res = run_stage(StageRun(tuned, {"x": tx, "y": ty}, duration=2.0, sim_stage=XY))
    assert all(v["rms_error_m"] < 1e-9 for v in res.stats.axes.values()), res.stats.axes
    # the command: the same, and a Procedure 1 of a stage refused by name
    out = tmp_path / "cli"
    assert (
        main(
            ["tune", "hysteresis", "--model", XY.source, "--mode", "auto", "--out", str(out), "--no-progress"]
        )
        == 0
    )
    assert "stage experiments for 2 axes" in capsys.readouterr().out
    assert (out / "x" / "tuning.json").exists() and (out / "tuned_stage.toml").exists()
    assert main(["tune", "spring", "--model", XY.source, "--out", str(tmp_path / "s")]) == 2
    assert "Procedure 2" in capsys.readouterr().err


def test_the_diagnosis_of_a_stage_names_the_coupling_then_each_axis(tmp_path, capsys):
    """A raster on the XY stage without the compensation: the coupling is fitted on the first 70 %
    of the run and closes the PI's residual on the rest (tens of nm to under a nanometre); then
    each axis, diagnosed on the voltage it sees, is at its floor (verdict none). An uncoupled
    stage's run finds no coupling and closes nothing."""
    from hil.stage_diagnosis import diagnose_stage

    span = _spans(XY, 4.0)
    tx, ty = raster(span, span, line_time=0.5, duration=4.0)
    res = run_stage(StageRun(XY, {"x": tx, "y": ty}, duration=4.0, record=tmp_path / "r.csv", decouple=False))
    d = diagnose_stage(XY, {a: load_recording(p) for a, p in res.records.items()})
    assert np.allclose(d.coupling, XY.coupling, rtol=0.05)
    for ax in ("x", "y"):
        rep = d.report[ax]
        assert rep["rms_before_m"] > 20e-9 and rep["rms_after_m"] < 1e-9, rep
        assert d.axes[ax].verdict == "none", (ax, d.axes[ax].verdict, d.axes[ax].effects)
    assert main(["diagnose", "--model", XY.source, str(tmp_path / "r.csv")]) == 0
    out = capsys.readouterr().out
    assert "axis x: coupling y +2.00 %" in out and "then on the voltage it sees: none" in out
    free = XY.without_coupling()
    res = run_stage(
        StageRun(free, {"x": tx, "y": ty}, duration=4.0, sim_stage=free, record=tmp_path / "f.csv")
    )
    d = diagnose_stage(free, {a: load_recording(p) for a, p in res.records.items()}, candidates=("weights",))
    assert np.max(np.abs(d.coupling)) < 1e-3 and all(abs(v["shrink"]) < 0.05 for v in d.report.values())


# --------------------------------------------------------------------------- a tester's round on stages


def _stage_file(tmp_path, name, y_amp=(-250.0, 250.0), c=0.02, extra_axes=()):
    axes = {"x": _axis_doc(), "y": _axis_doc(amplifier={"v_min": y_amp[0], "v_max": y_amp[1]})}
    for a in extra_axes:
        axes[a] = _axis_doc()
    n = len(axes)
    m = [[0.0 if i == j else (c if {i, j} == {0, 1} else 0.0) for j in range(n)] for i in range(n)]
    st = stage_from_dict({"axis": axes, "coupling": {"matrix": m}}, str(tmp_path / name))
    path = tmp_path / name
    st.save(path)
    return path


def test_a_raster_whose_compensation_leaves_an_axis_range_is_refused(tmp_path, capsys):
    # y unipolar (0..100 V), coupling 0.2: the inverse asked y for -41.7 V, 964 ticks at its 0 V
    # rail, exit 0, no word
    path = _stage_file(tmp_path, "amp.toml", y_amp=(0.0, 100.0), c=0.2)
    rc = main(["run", "--model", str(path), "--trajectory", "raster", "--record", str(tmp_path / "r.csv")])
    assert rc == 2
    err = capsys.readouterr().err
    assert (
        "axis y: with the coupling compensated its feedforward needs" in err and "--allow-saturation" in err
    )


def test_recordings_of_two_runs_or_one_axis_twice_are_refused(tmp_path, capsys):
    for name in ("scan", "liss"):
        args = ["run", "--model", XY.source, "--trajectory", "raster" if name == "scan" else "lissajous"]
        assert main([*args, "--duration", "2", "--record", str(tmp_path / f"{name}.csv")]) == 0
    capsys.readouterr()
    for ext in ("csv", "json"):  # x of one run, y of the other
        (tmp_path / f"mix_x.{ext}").write_bytes((tmp_path / f"scan_x.{ext}").read_bytes())
        (tmp_path / f"mix_y.{ext}").write_bytes((tmp_path / f"liss_y.{ext}").read_bytes())
    assert main(["identify", "--stage", XY.source, str(tmp_path / "mix.csv")]) == 2
    assert "of different runs" in capsys.readouterr().err
    assert main(["diagnose", "--model", XY.source, str(tmp_path / "mix.csv")]) == 2
    assert "of different runs" in capsys.readouterr().err
    x = str(tmp_path / "scan_x.csv")
    assert main(["plot", "--xy", x, x, "--out", str(tmp_path / "p.png")]) == 2
    assert "both recordings are of axis x" in capsys.readouterr().err
    # each axis's sidecar gives its own figures where a one-axis reader looks
    side = json.loads((tmp_path / "scan_y.json").read_text())["statistics"]
    assert side["rms_error_m"] == side["axes"]["y"]["rms_error_m"] != side["axes"]["x"]["rms_error_m"]
    assert side["axis"] == "y" and "stage" in side


def test_an_axis_held_still_is_no_reason_to_refuse_the_others_coupling(tmp_path, capsys):
    path = _stage_file(tmp_path, "xyz.toml", extra_axes=("z",))
    rec = tmp_path / "r.csv"
    assert (
        main(["run", "--model", str(path), "--trajectory", "raster", "--duration", "2", "--record", str(rec)])
        == 0
    )
    capsys.readouterr()
    assert main(["identify", "--stage", str(path), str(rec), "--json"]) == 0
    c = np.array(json.loads(capsys.readouterr().out)["coupling"])
    assert np.allclose(c[:2, :2], [[0, 0.02], [0.02, 0]], atol=1e-3) and np.allclose(c[2], 0, atol=1e-3)


def test_the_simulators_and_the_files_odd_options_are_refused(tmp_path, capsys):
    for args, says in (
        (["--axes", "x,x"], "at most once"),
        (["--axes", ""], "at most once"),
        (["--axes", "x", "--node-id", "1"], "give one"),
    ):
        assert main(["sim", "--model", XY.source, "--duration", "0.1", *args]) == 2, args
        assert says in capsys.readouterr().err, args
    doc = {"axis": {"x": _axis_doc(), "y": _axis_doc()}, "coupling": {"matrix": [[0.0, "0.02"], [0.02, 0.0]]}}
    with pytest.raises(ModelFileError, match="lists of 2 numbers"):
        stage_from_dict(doc, "s.toml")
    doc["coupling"]["matrix"] = [[0.0, -0.3], [0.0, 0.0]]
    with pytest.raises(ModelFileError, match="an entry of -0.3"):
        stage_from_dict(doc, "s.toml")


def test_a_csv_trajectory_on_a_stage_runs_its_own_length(tmp_path, capsys):
    csv_traj = tmp_path / "tr.csv"
    t = np.linspace(0.0, 2.0, 21)
    csv_traj.write_text(
        "t,y_ref\n" + "".join(f"{float(a)!r},{3e-6 * (1 - abs(float(a) - 1.0))!r}\n" for a in t)
    )
    rec = tmp_path / "r.csv"
    assert main(["run", "--model", XY.source, "--trajectory", str(csv_traj), "--record", str(rec)]) == 0
    assert "2000 ticks of 2 axes" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["identify", "--stage", "{stage}", "{rec}", "--t-end", "0.5"], "--t-end"),
        (["identify", "--stage", "{stage}", "{rec}", "--n", "2"], "--n"),
        (["diagnose", "--model", "{stage}", "{rec}", "--lag", "3"], "--lag"),
        (["diagnose", "--model", "{stage}", "{rec}", "--t-start", "1"], "--t-start"),
        (["tune", "hysteresis", "--model", "{stage}", "--rate", "250", "--out", "{tmp}/T"], "--rate"),
        (
            ["tune", "hysteresis", "--model", "{stage}", "--rt-priority", "5", "--out", "{tmp}/T"],
            "--rt-priority",
        ),
    ],
)
def test_an_option_a_stages_command_does_not_honour_is_refused_by_name(tmp_path, capsys, argv, flag):
    """Each gave the same result as without it, exit 0: a wrong answer given silently."""
    fill = {"stage": XY.source, "rec": str(tmp_path / "r.csv"), "tmp": str(tmp_path)}
    assert main([x.format(**fill) for x in argv]) == 2
    err = capsys.readouterr().err
    assert f"error: {flag}: not" in err, err
    assert not (tmp_path / "T").exists()


def test_a_killed_runs_axes_one_row_apart_are_read_to_the_rows_both_have(tmp_path, capsys):
    """SIGKILL between two axes' rows of one tick: x one row longer than y; every stage tool
    refused the run ("not every axis of one run")."""
    span = _spans(XY, 2.0)
    tx, ty = lissajous(span, span, 1.0, 1.5, 2.0)
    res = run_stage(StageRun(XY, {"x": tx, "y": ty}, duration=2.0, record=tmp_path / "k.csv"))
    for ax, p in res.records.items():  # as a kill leaves them: unfinished, y a row short
        side = p.with_suffix(".json")
        doc = json.loads(side.read_text())
        doc["finished"], doc["rows"] = False, None
        side.write_text(json.dumps(doc))
        if ax == "y":
            lines = p.read_text().splitlines(keepends=True)
            p.write_text("".join(lines[:-1]))
    assert main(["identify", "--stage", XY.source, str(tmp_path / "k.csv"), "--json"]) == 0
    out, err = capsys.readouterr()
    assert "did not finish" in err and "read to the 1999 rows every axis has" in err, err
    assert np.allclose(json.loads(out)["coupling"], XY.coupling, rtol=0.05)
    png = tmp_path / "k.png"
    assert main(["plot", "--xy", str(res.records["x"]), str(res.records["y"]), "--out", str(png)]) == 0
    # two rows apart is no kill's doing: refused as before
    p = res.records["y"]
    p.write_text("".join(p.read_text().splitlines(keepends=True)[:-1]))
    assert main(["identify", "--stage", XY.source, str(tmp_path / "k.csv")]) == 2
    assert "differ in length" in capsys.readouterr().err


def test_hil_sim_of_a_stage_names_what_it_cannot_do(capsys):
    assert main(["sim", "--model", XY.source, "--log", "a.blf"]) == 2
    assert "--log: the CAN log of one node's simulator" in capsys.readouterr().err
    assert main(["sim", "--model", XY.source, "--fault", "drop=0.01"]) == 2
    assert "--fault: faults are injected into one node's simulator" in capsys.readouterr().err

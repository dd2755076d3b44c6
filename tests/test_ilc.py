"""``hil learn``: iterative learning control over CAN on the simulated node (lock-step)."""

import json
import os

import pytest

from hil import trajectories as T
from hil.bus import BusConfig
from hil.cli import main
from hil.compare import default_rig
from hil.compensation.ilc import learn
from hil.model import load_model

HOST = load_model()


@pytest.mark.parametrize("kind", ["p", "model"])
def test_learning_reduces_the_error(tmp_path, kind):
    rig = default_rig()  # creep and a 300 Hz mode the host's PI model lacks
    host = HOST
    if kind == "model":  # the model-based update knows the mode
        from dataclasses import replace

        host = replace(HOST, effects={"dynamics": dict(rig.effects["dynamics"])})
    res = learn(
        host,
        T.by_name("triangle", HOST, 1.0),
        tmp_path / "ilc",
        iterations=3,
        bus=BusConfig("virtual", f"ilc-{kind}-{os.getpid()}"),
        sim_model=rig,
        progress=False,
        kind=kind,
    )
    assert len(res.rms) == 4 and len(res.records) == 4
    assert res.rms[-1] < 0.5 * res.rms[0]
    assert all(b <= a * 1.05 for a, b in zip(res.rms, res.rms[1:], strict=False))  # no divergence
    assert (tmp_path / "ilc" / "ilc_rms.png").stat().st_size > 0
    doc = json.loads((tmp_path / "ilc" / "tuning.json").read_text())
    assert doc["kind"] == "ilc" and len(doc["steps"]) == 4


def test_cli_learn_json(tmp_path, capsys):
    rig = default_rig()
    rig.save(tmp_path / "rig.toml")
    argv = ["learn", "--sim-model", str(tmp_path / "rig.toml"), "--iterations", "2", "--duration", "0.5"]
    argv += ["--out", str(tmp_path / "l"), "--json", "--no-progress", "--channel", f"ilc-cli-{os.getpid()}"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["iterations"] == 2 and out["rms_error_m"][-1] < out["rms_error_m"][0]


@pytest.mark.parametrize(
    "bad",
    [
        ["--iterations", "0"],
        ["--gain", "3"],
        ["--q-hz", "600"],
        ["--q-hz", "1e-9"],  # hostile test 14: "error: Singular matrix", naming nothing
        ["--kind", "x"],
        ["--model", "no.toml"],
    ],
)
def test_cli_learn_bad_input_exit_2(tmp_path, capsys, bad):
    assert main(["learn", "--out", str(tmp_path / "l"), *bad]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0] and (bad[0] in err[0] or bad[1] in err[0]), err
    assert not (tmp_path / "l").exists()


def test_a_stopped_learning_keeps_what_it_learnt_in_its_result_file(tmp_path):
    # hostile test 13: interrupted after 15 iterations, tuning.json said learnt_rms_v 0.0 while
    # the last iteration's sidecar said 7.97 V
    def stop_after_two(j, rms, mx):
        if j == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        learn(
            HOST,
            T.by_name("triangle", HOST, 0.5),
            tmp_path / "l",
            iterations=5,
            bus=BusConfig("virtual", f"ilc-stop-{os.getpid()}"),
            sim_model=default_rig(),
            progress=False,
            callback=stop_after_two,
        )
    doc = json.loads((tmp_path / "l" / "tuning.json").read_text())
    assert doc["ilc"]["iterations"] == 2 and doc["ilc"]["learnt_rms_v"] > 0


@pytest.mark.parametrize("delay", [0, 2, 5])
def test_lead_estimated_from_the_feedforward_and_the_position(delay):
    import numpy as np

    from hil.compensation.ilc import estimate_lead

    u = np.interp(np.arange(4000), [0, 500, 1500, 2500, 3500, 4000], [0, 50, -20, 60, 0, 10])
    y = np.concatenate([np.zeros(1 + delay), u[: u.size - 1 - delay]]) * 1e-7  # y[k] answers u[k-1-d]
    y += np.random.default_rng(0).normal(0, 1e-9, y.size)
    assert estimate_lead(u, y) == delay


def test_cli_learn_refuses_a_reference_beyond_the_stroke_before_anything_is_driven(tmp_path, capsys):
    """A CSV in um where m is meant: as ``hil run``, refused before the first iteration (exit 2)."""
    traj = tmp_path / "um.csv"
    traj.write_text("t,y_ref\n0,0\n1,2\n2,0\n")
    argv = ["learn", "--trajectory", str(traj), "--duration", "2", "--iterations", "2"]
    assert main([*argv, "--out", str(tmp_path / "l")]) == 2
    err = capsys.readouterr().err
    assert "um.csv" in err and "outside [-250, 250] V" in err
    assert not (tmp_path / "l").exists()

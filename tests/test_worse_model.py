"""A model whose diagnosis did worse on its report data than the model it was diagnosed against is
not the feedforward silently: the diagnosis writes what it saw (``[diagnosis]``), ``hil run`` and
``hil learn`` refuse it before anything is driven, the demo's row runs the nominal in its place.

The case is real, not written by hand: a feedback-only identification run that passes the input's
range once (one 4 s triangle) on a rig with an asymmetric output map; against the identified model,
a denser threshold grid beside a drift of degree 5 fits the fit rows (time and input go together
on one pass) and is 35 times worse on the held-out final block. Fed forward it tracked 45 nm RMS
where the identified model tracks 6.6 nm (``scripts/bench_compensation.py``, rig asymmetry)."""

import copy

import numpy as np
import pytest

from hil.bus import BusConfig
from hil.cli import main
from hil.diagnose import diagnose
from hil.experiment import Experiment, run
from hil.formats import load_recording
from hil.identify import identify
from hil.model import load_model, worse_problem
from hil.trajectories import triangle
from hil.tuning import equidistant_thresholds

HOST = load_model()


@pytest.fixture(scope="module")
def one_pass(tmp_path_factory):
    """The identification run of one pass, its identified model and the diagnosis of it."""
    d = tmp_path_factory.mktemp("one_pass")
    rig = copy.deepcopy(HOST)
    rig.effects = {"asymmetry": {"levels": [3e-6, 6e-6], "gains": [0.05, 0.05]}}
    rig.encoder.noise = 1e-9
    a = HOST.amplifier
    amp = float(np.sum(np.asarray(HOST.weights) * (0.8 * a.v_max - np.asarray(HOST.thresholds))))
    rec_path = d / "ident.csv"
    exp = Experiment(
        HOST,
        triangle(amp, 4.0, 4.0),
        use_feedforward=False,
        bus=BusConfig("virtual", "worse-model"),
        sim_model=rig,
        record=rec_path,
        seed=7,
    )
    run(exp)
    rec = load_recording(rec_path)
    r = equidistant_thresholds(4, a.v_max)
    nominal = copy.deepcopy(HOST)
    nominal.thresholds = [float(x) for x in r]
    nominal.weights = [float(x) for x in np.maximum(identify(rec.u, rec.y, thresholds=r).weights, 0.0)]
    nominal.source = str(d / "nominal.toml")
    nominal.save(nominal.source)
    diag = diagnose(rec, nominal, warmup=0.5, candidates=("weights", "drift", "thresholds"))
    return {"dir": d, "nominal": nominal, "diag": diag, "rec": rec_path}


def test_the_diagnosis_says_in_the_model_what_its_correction_did_on_the_report_data(one_pass):
    diag = one_pass["diag"]
    assert diag.transfers is False and diag.how_far["shrink"] < -1  # far worse on the final block
    section = diag.model.notes["diagnosis"]
    assert section["report_shrink"] == pytest.approx(diag.how_far["shrink"])
    assert section["report_rms_after_m"] > section["report_rms_before_m"]
    assert section["verdict"] == diag.verdict and section["transfers"] is False
    path = diag.write_model(one_pass["dir"] / "augmented.toml")
    back = load_model(path)  # the section survives the file
    assert back.notes["diagnosis"]["report_shrink"] == pytest.approx(section["report_shrink"])
    problem = worse_problem(back)
    assert problem is not None and str(path) in problem and "[diagnosis]" in problem
    assert worse_problem(one_pass["nominal"]) is None  # no diagnosis wrote it


def test_a_diagnosis_that_did_no_worse_leaves_the_model_runnable(one_pass, tmp_path):
    # the same recording, the asymmetry candidate: nothing chosen, the report RMS unchanged
    diag = diagnose(
        load_recording(one_pass["rec"]), one_pass["nominal"], warmup=0.5, candidates=("weights", "asymmetry")
    )
    assert diag.model.notes["diagnosis"]["report_shrink"] >= 0
    assert worse_problem(load_model(diag.write_model(tmp_path / "m.toml"))) is None


def test_hil_run_refuses_the_worse_model_before_anything_is_driven(one_pass, capsys):
    d = one_pass["dir"]
    model = one_pass["diag"].write_model(d / "refused.toml", force=True)
    rec = d / "r.csv"
    rc = main(
        ["run", "--model", str(model), "--duration", "0.5", "--record", str(rec), "--channel", "worse-a"]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "refused.toml" in err and "worse than the model it was diagnosed against" in err
    assert "--allow-worse-model" in err
    assert not rec.exists()  # refused before the bus or a file was opened
    # feedback alone does not use the model's feedforward: it runs
    common = ["run", "--model", str(model), "--duration", "0.2", "--force"]
    assert main([*common, "--no-ff", "--record", str(d / "fb.csv"), "--channel", "worse-b"]) == 0
    # the user's explicit choice runs it
    assert main([*common, "--allow-worse-model", "--record", str(d / "ok.csv"), "--channel", "worse-c"]) == 0


def test_hil_learn_refuses_it_too(one_pass, capsys):
    d = one_pass["dir"]
    model = one_pass["diag"].write_model(d / "refused_learn.toml", force=True)
    rc = main(
        ["learn", "--model", str(model), "--iterations", "1", "--duration", "0.5", "--out", str(d / "ilc")]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "refused_learn.toml" in err and "--allow-worse-model" in err
    assert not (d / "ilc").exists()


def test_a_worse_section_written_by_hand_is_read_the_same_way(tmp_path, capsys):
    text = HOST.to_toml() + "\n[diagnosis]\nreport_shrink = -0.5\n"
    p = tmp_path / "m.toml"
    p.write_text(text)
    assert worse_problem(load_model(p)) is not None
    p.write_text(HOST.to_toml() + "\n[diagnosis]\nreport_shrink = 0.25\n")
    assert worse_problem(load_model(p)) is None


@pytest.mark.parametrize(
    "line, says",
    [
        # hostile test 6: each of these ran as "no claim", exit 0
        ("report_shrink = nan", "report_shrink must be a finite number"),
        ('report_shrink = "-0.5"', "report_shrink must be a number"),
        ("report_shrink = [-1.0]", "report_shrink must be a number"),
        ("report_shrink = true", "report_shrink must be a number"),
        ("verdict = 5", "verdict must be a string"),
        ("report_rms_after_m = -1.0", "report_rms_after_m is an RMS"),
        ("shrink = -1.0", "unknown key(s) shrink"),
        ("report_shrink = {a = 1}", "report_shrink must be a number"),
    ],
)
def test_a_diagnosis_section_the_tools_cannot_read_is_refused(tmp_path, capsys, line, says):
    p = tmp_path / "m.toml"
    p.write_text(HOST.to_toml() + f"\n[diagnosis]\n{line}\n")
    rc = main(["run", "--model", str(p), "--duration", "0.2", "--record", str(tmp_path / "r.csv")])
    err = capsys.readouterr().err
    assert rc == 2 and "m.toml: [diagnosis] " in err and says in err, err
    assert not (tmp_path / "r.csv").exists()


def test_a_diagnosis_key_that_is_no_table_is_refused(tmp_path):
    from hil.errors import ModelFileError

    p = tmp_path / "m.toml"
    p.write_text("diagnosis = 3\n" + HOST.to_toml())
    with pytest.raises(ModelFileError, match=r"\[diagnosis\] must be a table"):
        load_model(p)


def test_a_drift_fitted_on_one_pass_is_said_to_be_unidentifiable(one_pass):
    from hil.cli.diagnose import one_pass_notes

    rec = load_recording(one_pass["rec"])
    diag = one_pass["diag"]
    assert "drift" in diag.effects
    (note,) = one_pass_notes(rec.u, diag.effects)
    assert "1 time(s) up and 1 down" in note and "two cycles or more" in note
    assert one_pass_notes(rec.u, ["creep", "weights"]) == []  # only a drift is at stake
    two = triangle(1.0, 2.0, 4.0).sample(1e-3, 4.0)  # two cycles: the same level passed twice each way
    assert one_pass_notes(two, diag.effects) == []


@pytest.mark.parametrize(
    "u, expected",
    [
        (triangle(1.0, 4.0, 4.0).sample(1e-3, 4.0), (1, 1)),
        (triangle(1.0, 1.0, 4.0).sample(1e-3, 4.0), (4, 4)),
        (np.linspace(0.0, 1.0, 100), (1, 0)),
        (np.linspace(1.0, 0.0, 100), (0, 1)),
        (np.zeros(50), (0, 0)),
        # a ripple of a tenth of the range on a ramp: no reversal
        (np.linspace(0.0, 1.0, 1000) + 0.05 * np.sin(np.linspace(0.0, 60.0, 1000)), (1, 0)),
    ],
)
def test_sweeps_count_the_passes_over_half_the_range(u, expected):
    from hil.diagnose.where import sweeps

    assert sweeps(u) == expected

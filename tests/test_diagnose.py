"""The sim-to-real diagnosis, blind on the truth rig (independent physics, every effect in another
form than its candidate, held-out data of another trajectory), its data roles and its bad input."""

import json
import math

import numpy as np
import pytest

from firmware_sim.truth_rig import truth_record
from hil import trajectories as T
from hil.bus import BusConfig
from hil.cli import main
from hil.diagnose import CANDIDATES, Diagnosis, DiagnosisError, diagnose
from hil.diagnose.fit import CONTRAST_EDGE, F_MAX, RATE_CONTRAST, ZIGZAG_SHARE, at_bound, rate_contrast
from hil.diagnose.roles import balanced_starts, make_roles
from hil.diagnose.search import AT_FLOOR, OWN_SHARE, REFIT_SHARE
from hil.experiment import Experiment, run
from hil.formats import load_recording
from hil.model import DEFAULT_MODEL, load_model
from hil.recording import Recording

MODEL = load_model()


def _rec(effects, seed=0, duration=8.0, traj=None, **kw):
    t, u, y = truth_record(MODEL, effects, duration=duration, seed=seed, traj_seed=traj, **kw)
    return Recording({"t": t, "u": u, "y": y}, {}, "truth rig")


def _bench_case(effects, seed, candidates=CANDIDATES, select_balanced=True, **kw):
    """A case as ``scripts/bench_diagnosis.py`` runs it: a 12 s fit recording of the truth rig of
    ``seed`` and a 12 s validation recording of the same rig along another trajectory, diagnosed.
    ``select_balanced=False``: the fixed select blocks the rules before 2026-12-24 were shaped on,
    where a rule's test needs the case it was shaped on (moved blocks see other rows)."""
    fit = _rec(effects, seed=seed, duration=12.0, **kw)
    val = _rec(effects, seed=seed, duration=12.0, traj=seed + 500, **kw)
    return diagnose(fit, MODEL, val, candidates=candidates, select_balanced=select_balanced)


def _pi(v, r, w):
    """A PI model's output, written here apart from ``hil.hysteresis``: play operators
    ``z_i = max(v - r_i, min(v + r_i, z_i))`` from the virgin state, weighted by ``w``."""
    z = np.maximum(v[0] - r, np.minimum(v[0] + r, 0.0))
    y = np.empty(len(v))
    for k, vk in enumerate(v):
        z = np.maximum(vk - r, np.minimum(vk + r, z))
        y[k] = z @ w
    return y


def _csv(path, rec):
    path.write_text(
        "t,u,y\n"
        + "\n".join(
            f"{a!r},{b!r},{c!r}"
            for a, b, c in zip(rec.t.tolist(), rec.u.tolist(), rec.y.tolist(), strict=True)
        )
    )
    return path


def test_null_case_is_at_the_noise_floor():
    d = diagnose(_rec({}, seed=3), MODEL, _rec({}, seed=3, traj=53))
    assert isinstance(d, Diagnosis)
    assert d.verdict == "none" and d.effects == []
    assert d.how_far["rms_before"] < 1.3 * d.how_far["noise_floor"]


@pytest.mark.parametrize("effect", ["delay", "creep"])
def test_hidden_effect_found_on_another_trajectory(effect):
    """Fit on one trajectory, report on another; the truth rig's delay is a band-limited FFT shift
    and its creep a log law (odd seeds: zero static gain), not the candidates' forms."""
    d = diagnose(_rec({effect: 0.8}, seed=1), MODEL, _rec({effect: 0.8}, seed=1, traj=71))
    assert d.verdict == effect, d.effects
    assert d.how_far["shrink"] > 0.5
    assert d.how_far["held_out"] == "validation recording"
    names = [c["effect"] for c in d.candidates]
    assert sorted(names) == sorted(CANDIDATES)
    for c in d.candidates:
        assert c["shrink"] == pytest.approx(1 - c["rms_after"] / c["rms_before"])
    (own,) = [c for c in d.contributions if c["effect"] == effect]
    assert own["loss_without_report"] > 0.5  # the final model is much worse without it
    json.dumps(d.to_json(), allow_nan=False)
    shares = [r["share"] for r in d.where]
    assert shares == sorted(shares, reverse=True) and shares[0] > 0


def test_roles_never_overlap():
    t = np.arange(5000) * 1e-3
    r = make_roles(t, 0.5)
    assert not set(r.fit) & set(r.select) and not set(r.report) & (set(r.fit) | set(r.select))
    assert r.report.min() > max(r.fit.max(), r.select.max())  # the final block
    assert t[min(r.fit.min(), r.select.min())] >= 0.5  # the warm-up in no role
    rv = make_roles(t, 0.5, t[:3000])
    assert not set(rv.report_validate) & set(rv.offset_validate)
    assert rv.report.size == 0 and rv.report_validate.size > 2000


def test_select_blocks_are_contiguous_or_spread_over_the_recording():
    """The select blocks the search's "three of four" rule counts: by default four contiguous
    sixteenths; with ``pieces`` each block is that many short pieces across the whole recording.
    Either way the blocks are disjoint, cover the select rows, and a missed tick's row leaves them."""
    t = np.arange(8000) * 1e-3
    for pieces in (1, 4):
        r = make_roles(t, 0.0, t, pieces=pieces)
        blocks = r.select_blocks
        assert len(blocks) == 4 and sum(b.size for b in blocks) == r.select.size
        assert np.array_equal(np.sort(np.concatenate(blocks)), r.select)
        spans = [float(t[b[-1]] - t[b[0]]) for b in blocks]
        runs = [1 + int(np.count_nonzero(np.diff(b) > 1)) for b in blocks]
        assert runs == [pieces] * 4
        if pieces == 1:
            assert max(spans) < 0.1 * t[-1]  # one sixteenth each
        else:
            assert min(spans) > 0.7 * t[-1]  # every block sees the whole recording
    filled = np.zeros(t.size, bool)
    filled[r.select_blocks[2][:5]] = True
    kept = r.without(filled)
    assert kept.select_blocks[2].size == r.select_blocks[2].size - 5
    assert not set(kept.select_blocks[2]) & set(np.flatnonzero(filled))
    with pytest.raises(DiagnosisError, match="pieces"):
        make_roles(t, 0.0, pieces=0)


def test_validate_of_another_length_with_warmup_via_the_cli(tmp_path, capsys):
    """Issue 9's crash: a --validate recording of another length together with --warmup. The
    augmented model goes beside the recording and runs in the simulator; the JSON is strict."""
    fit = _csv(tmp_path / "fit.csv", _rec({"creep": 0.8}, seed=2, duration=8.0))
    val = _csv(tmp_path / "val.csv", _rec({"creep": 0.8}, seed=2, duration=6.0, traj=9))
    rep = tmp_path / "report"
    args = ["diagnose", str(fit), "--model", str(DEFAULT_MODEL), "--validate", str(val), "--warmup", "0.5"]
    assert main([*args, "--json", "-"]) == 0
    text = capsys.readouterr().out
    doc = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON: {c}"))
    assert doc["verdict"] == "creep" and doc["roles"]["report"]["recording"] == "validation"
    aug = tmp_path / "fit_augmented.toml"
    assert doc["augmented_model"] == str(aug)
    # a second run keeps the first model unless --force
    assert main(args) == 2
    assert "exists" in capsys.readouterr().err
    assert main([*args, "--force", "--report", str(rep), "--model-out", str(aug)]) == 0
    assert (rep / "summary.md").read_text().startswith("# Sim-to-real diagnosis")
    model = load_model(aug)
    assert "creep" in model.effects
    # the augmented model runs in the simulator: a closed-loop step on it completes, and the creep it
    # carries shows as a tracking error the nominal rig does not have
    nominal = load_model(DEFAULT_MODEL)
    runs = [
        run(Experiment(nominal, T.step(2e-6, 0.6), sim_model=m, bus=BusConfig("virtual", f"aug-{i}")))
        for i, m in enumerate((model, nominal))
    ]
    assert [r.stats.stop_reason for r in runs] == ["completed", "completed"]
    assert runs[0].stats.rms_error_m > 3 * runs[1].stats.rms_error_m


@pytest.mark.parametrize(
    "case, msg",
    [
        ("rate", "same rate"),
        ("warmup_long", "warm-up must be shorter"),
        ("warmup_nan", "--warmup must be a finite"),
        ("window", "too few"),
        ("range", "outside the model's amplifier range"),
        ("gaps", "uneven sampling or a gap"),
        ("out_over_input", "overwrite an input"),
        ("y_in_um", "is y in metres"),
        ("t_in_ms", "is t in seconds"),
        ("validate_t_in_ms", "val.csv: sampled every 1 s (1 Hz), under a hundredth"),
    ],
)
def test_bad_input_is_one_line_exit_2(tmp_path, capsys, case, msg):
    rec = _rec({}, seed=0, duration=3.0)
    fit = _csv(tmp_path / "fit.csv", rec)
    args = ["diagnose", str(fit), "--model", str(DEFAULT_MODEL)]
    if case == "rate":
        slow = Recording({"t": rec.t[::2] * 1.0, "u": rec.u[::2], "y": rec.y[::2]}, {}, "x")
        slow.columns["t"] = np.arange(slow.t.size) * 2e-3
        args += ["--validate", str(_csv(tmp_path / "val.csv", slow))]
    elif case == "warmup_long":
        args += ["--warmup", "3.5"]
    elif case == "warmup_nan":
        args += ["--warmup", "nan"]
    elif case == "window":
        args += ["--t-start", "1.0", "--t-end", "1.15"]
    elif case == "range":
        small = tmp_path / "small.toml"
        m = load_model()
        m.amplifier.v_max = 100.0
        m.save(small)
        args[3] = str(small)
    elif case == "gaps":
        keep = np.random.default_rng(0).random(rec.t.size) > 0.1  # 10 % of the rows dropped
        _csv(fit, Recording({k: v[keep] for k, v in rec.columns.items()}, {}, "x"))
    elif case == "out_over_input":
        args += ["--model-out", str(fit)]
    elif case == "y_in_um":  # another tool's units (tester 19: exit 0, weights 10^6 too large)
        _csv(fit, Recording({"t": rec.t, "u": rec.u, "y": rec.y * 1e6}, {}, "x"))
    elif case in ("t_in_ms", "validate_t_in_ms"):
        src = rec if case == "t_in_ms" else _rec({}, seed=0, duration=3.0, traj=500)
        ms = Recording({"t": src.t * 1e3, "u": src.u, "y": src.y}, {}, "x")
        if case == "t_in_ms":
            _csv(fit, ms)
        else:
            args += ["--validate", str(_csv(tmp_path / "val.csv", ms))]
    before = fit.read_bytes()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert msg in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert fit.read_bytes() == before
    assert not (tmp_path / "fit_augmented.toml").exists()


def test_library_refuses_the_same_bad_input():
    rec = _rec({}, seed=0, duration=3.0)
    with pytest.raises(DiagnosisError, match="warm-up must be shorter"):
        diagnose(rec, MODEL, warmup=10.0)
    with pytest.raises(DiagnosisError, match="unknown candidate"):
        diagnose(rec, MODEL, candidates=("weights", "gremlins"))


def test_a_model_identified_on_real_data_runs_stably(real_data, tmp_path, capsys):
    """The DBO stage moves about 5 um/V, 100 times the default model's: the identified model's
    feedback gains are scaled to it, so `hil run` on it is stable (tester 3: it stopped at once
    with `Unstable`, the default's beta kept)."""
    m = tmp_path / "dbo.toml"
    src = real_data / "dbo_piezo_Model_Vi_Do.dat"
    assert main(["identify", str(src), "--n", "8", "--v-min", "0", "--v-max", "3.6", "--out", str(m)]) == 0
    model, default = load_model(m), load_model()
    scale = sum(default.weights) / sum(model.weights)
    assert model.controller.beta == pytest.approx(default.controller.beta * scale)
    assert model.notes["identification"]["feedback_gain_scale"] == pytest.approx(scale)
    capsys.readouterr()
    args = ["run", "--model", str(m), "--duration", "0.5", "--record", str(tmp_path / "r.csv"), "--json"]
    assert main(args) == 0, capsys.readouterr().err
    assert json.loads(capsys.readouterr().out)["stop_reason"] == "completed"


def test_identify_writes_only_models_hil_run_accepts(tmp_path, capsys):
    from hil.hysteresis import InverseFeedforward

    rec = _rec({}, seed=0, duration=3.0)
    neg = Recording({"t": rec.t, "u": -rec.u - 1.0, "y": -rec.y}, {}, "neg")  # all-negative input
    src = _csv(tmp_path / "neg.csv", neg)
    out = tmp_path / "m.toml"
    assert main(["identify", str(src), "--n", "50", "--out", str(out)]) == 0
    m = load_model(out)
    assert m.weights[0] > 0 and (m.amplifier.v_min, m.amplifier.v_max) == (-250.0, 250.0)
    InverseFeedforward(m.thresholds, m.weights, u_min=m.amplifier.v_min, u_max=m.amplifier.v_max)
    capsys.readouterr()
    ok = _csv(tmp_path / "ok.csv", rec)
    out2 = tmp_path / "m2.toml"
    assert (
        main(
            [
                "identify",
                str(ok),
                "--thresholds",
                "0,50,100",
                "--v-min",
                "0",
                "--v-max",
                "240",
                "--out",
                str(out2),
            ]
        )
        == 0
    )
    m2 = load_model(out2)
    assert m2.thresholds == [0.0, 50.0, 100.0] and m2.amplifier.v_max == 240.0
    const = Recording({"t": rec.t, "u": rec.u, "y": np.full(rec.t.size, 1e-6)}, {}, "c")
    cases = [
        (
            ["identify", str(_csv(tmp_path / "const.csv", const)), "--out", str(tmp_path / "c.toml")],
            "constant",
        ),
        (["identify", str(ok), "--out", str(ok)], "overwrite an input"),
        (["identify", str(ok), "--thresholds", "0,100,300", "--out", str(tmp_path / "h.toml")], "not below"),
        (["identify", str(ok), "--v-min", "0", "--v-max", "100"], "outside the amplifier range"),
        (["identify", str(ok), "--out", str(out2)], "exists"),
    ]
    for argv, msg in cases:
        before = ok.read_bytes()
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1, err
        assert ok.read_bytes() == before
    assert not (tmp_path / "c.toml").exists() and not (tmp_path / "h.toml").exists()


def test_dbo_both_directions(real_data, tmp_path, capsys):
    """Identify on one DBO file, diagnose it validated on the other, both ways (as the README
    reports): a physical verdict and over 40 % held-out shrink each way, an effect found both."""
    files = real_data / "dbo_piezo_Model_Vi_Do.dat", real_data / "dbo_piezo_Test_Vi_Do_Di.dat"
    found = []
    for fit, other in (files, files[::-1]):
        m = tmp_path / f"{fit.stem}.toml"
        argv = ["identify", str(fit), "--n", "8", "--v-min", "0", "--v-max", "3.6", "--out", str(m)]
        assert main(argv) == 0
        out = tmp_path / f"{fit.stem}.json"
        argv = ["diagnose", str(fit), "--model", str(m), "--validate", str(other), "--warmup", "1"]
        assert main([*argv, "--json", str(out), "--model-out", str(tmp_path / f"{fit.stem}_aug.toml")]) == 0
        doc = json.loads(out.read_text())
        assert doc["verdict"] not in ("none", "unexplained", "weights"), (fit.name, doc["verdict"])
        assert doc["how_far"]["shrink"] > 0.4, (fit.name, doc["how_far"]["shrink"])
        found.append(set(doc["effects"]) - {"weights"})
    assert found[0] & found[1], found


@pytest.mark.parametrize("hidden", [None, "creep"])
def test_loop_recording_over_can_is_diagnosed(tmp_path, hidden):
    """A closed-loop recording made through the loop over CAN (its sidecar says y lags u by one
    tick) against the model the simulated rig departs from."""
    import copy

    from firmware_sim.truth_rig import excitation
    from hil.experiment import Experiment, run
    from hil.hysteresis import PrandtlIshlinskii
    from hil.trajectories import Trajectory

    t, u = excitation(8.0, 1e-3, 0)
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
    assert d.verdict == (hidden or "none")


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
        aug = tmp_path / f"aug_{path.suffix[1:]}.toml"
        assert (
            main(
                ["diagnose", str(path), "--model", str(DEFAULT_MODEL), "--json", "-", "--model-out", str(aug)]
            )
            == 0
        )
        assert json.loads(capsys.readouterr().out)["verdict"] == "none"


def test_a_select_improvement_must_beat_what_noise_could_do():
    """``mse_drop``: a correction that is in the data is many standard errors; one fitted to other
    noise (not in these samples) gives a drop below zero on average, never three errors."""
    from hil.diagnose.search import mse_drop

    rng = np.random.default_rng(0)
    n, floor = 3000, 1e-9
    e = floor * rng.standard_normal(n)
    signal = 0.3e-9 * np.sin(np.linspace(0, 20, n))  # a third of the noise, but in the data
    drop, se = mse_drop(e + signal, e, floor)
    assert drop / se > 4  # about sqrt(n) rms(signal) / (2 floor) = 5.8
    zs = []
    for k in range(20):
        fitted = 0.3e-9 * np.sin(np.linspace(0, 20, n) + k)  # a correction the data do not have
        drop, se = mse_drop(e, e - fitted, floor)
        zs.append(drop / se)
    assert max(zs) < 3 and np.mean(zs) < 0


def test_pair_second_effect_found():
    """A drift under a resonance: beyond the weight refit neither pays alone (each one's fit is
    spoilt by the other), tried as a pair the two pay together. Both are found and the refit that
    stood in for them is dropped. (On seed 1, used here until the drift's rate could be read at
    rest, the drift now pays alone at rest and the resonance beside it; on seed 6 neither pays
    alone and the pair is still needed.)"""
    e = {"dynamics": 0.7, "drift": 0.7}
    cands = ("weights", "dynamics", "drift")  # no pairs but the one: a lean test
    d = _bench_case(e, 6, cands, select_balanced=False)  # the blocks it was shaped on
    (first,) = [s for s in d.steps if s.get("chosen") and s["round"] == 1]
    assert first["effect"] == "drift+dynamics"
    assert {"dynamics", "drift"} <= set(d.effects), d.effects
    assert "weights" not in d.effects
    assert d.how_far["shrink"] > 0.6


def test_ride_along_weights_dropped_by_elimination():
    """An output nonlinearity: the weight refit pays first (it absorbs most of ``y + k y^2``), the
    asymmetry beyond it; once the asymmetry is in the refit no longer pays and is eliminated."""
    e = {"asymmetry": 1.0}
    d = diagnose(_rec(e, seed=1, duration=6.0), MODEL, _rec(e, seed=1, duration=6.0, traj=501))
    assert d.candidates[0]["effect"] == "weights" and d.candidates[0]["accepted"]
    assert d.effects == ["asymmetry"] and d.verdict == "asymmetry"
    dropped = [s for s in d.steps if str(s.get("step", "")).startswith("dropped")]
    assert [s["effect"] for s in dropped] == ["weights"]
    assert d.how_far["rms_after"] < d.how_far["rms_weights_only"]


def test_a_chosen_asymmetry_takes_finer_dead_zones_when_they_pay(monkeypatch):
    """The search judges the asymmetry on three dead zones; the chosen model's refit takes a finer
    grid when its extra gains pay on the select samples (fitted without them): the truth rig's
    quadratic output map, which three hinges follow coarsely, is then closer on the report
    recording (on the compensation benchmark's rig, dead zones at 3 and 6 um, the augmented
    feedforward's error on another trajectory went from 2.1x to 1.3x its own on the recorded one)."""
    from hil.diagnose import fit as F

    e = {"asymmetry": 1.0}
    fit, val = _rec(e, seed=1, duration=6.0), _rec(e, seed=1, duration=6.0, traj=501)
    d = diagnose(fit, MODEL, val)
    assert d.verdict == "asymmetry"
    (asym,) = [x for x in d.model.effects if x == "asymmetry"]
    levels = d.model.effects[asym]["levels"]
    assert len(levels) in F.ASYMMETRY_KNOTS[1:], levels
    monkeypatch.setattr(F, "ASYMMETRY_KNOTS", (3,))
    coarse = diagnose(fit, MODEL, val)
    assert coarse.effects == d.effects and len(coarse.model.effects["asymmetry"]["levels"]) == 3
    assert d.how_far["rms_after"] < coarse.how_far["rms_after"]


def test_an_effect_beside_another_owns_three_quarters_of_the_floor():
    """A 120 Hz resonance beside a drift (seed 33 of the truth rig): beside the drift it takes the
    select RMS from 1.47 to 1.16 nm at a 1.03 nm floor, 27 standard errors, owning 0.87 of the
    floor. Near the floor no effect can own all of it (one that takes a select RMS below 1.41 times
    the floor to the floor owns less), so the rule of a whole floor dropped the resonance, and the
    report recording, which it fits, shrank 49 % instead of 87 %. Three quarters of the floor:
    what takes a residual 25 % above the floor down to it."""
    e = {"dynamics": 0.7, "drift": 0.7}
    cands = ("weights", "drift", "dynamics")
    d = _bench_case(e, 33, cands, select_balanced=False)  # the blocks it was shaped on
    assert {"dynamics", "drift"} <= set(d.effects), d.effects
    floor = d.how_far["noise_floor"]
    (c,) = [c for c in d.contributions if c["effect"] == "dynamics"]
    assert OWN_SHARE * floor <= c["own_select_rms"] < floor  # owns less than the floor, and is kept
    assert d.how_far["shrink"] > 0.8


def test_a_weak_resonance_beside_a_drift_owns_six_tenths_of_the_floor():
    """A 120 Hz resonance beside a drift (seed 73 of the truth rig), weakly excited on this
    trajectory: beside the drift it takes the select RMS from 1.30 to 1.12 nm at a 1.00 nm floor,
    13 standard errors, in every select block, the BIC better by hundreds, but owns 0.66 of the
    floor, so three quarters dropped it and the report recording shrank 47 % with the drift
    alone. With the resonance's fast pole in its form (``Dynamics.tau``) the delays a fast
    amplifier pole left beside it (0.52-0.67 of the floor) are gone, which three quarters was set
    to keep out; six tenths of the floor is what takes a residual 17 % above the floor down to it."""
    e = {"dynamics": 0.7, "drift": 0.7}
    cands = ("weights", "drift", "dynamics", "delay")
    d = _bench_case(e, 73, cands, select_balanced=False)  # the blocks it was shaped on
    assert {"dynamics", "drift"} <= set(d.effects), d.effects
    floor = d.how_far["noise_floor"]
    beside = [s for s in d.steps if s["effect"] == "dynamics" and s.get("chosen")]
    # the case of the rule: it owns at least six tenths of the floor (0.66 beside the ramp drift this
    # was shaped on, 0.80 beside the drift of chosen degree, which leaves the resonance more to own)
    assert beside and OWN_SHARE * floor <= beside[0]["own_rms"] < floor
    assert "delay" not in d.effects
    assert d.how_far["shrink"] > 0.6


def test_the_weights_refit_beside_the_strongest_rate_law_owns_one_and_a_half_floors():
    """The strongest rate law (seed 40 of the truth rig, a log law, the candidate's Hill law fitted
    to it): the rate law alone leaves 1.5 floors of select RMS, and a weight refit beside it takes
    that to about the floor, owning 1.1 floors. But it mends the rate law's form, not the weights:
    the report recording got worse with it. N free slopes beside a physical form must own one and a
    half floors (``REFIT_SHARE``)."""
    e = {"rate_dependence": 1.0}
    cands = ("weights", "rate_dependence")
    d = _bench_case(e, 40, cands)
    assert d.effects == ["rate_dependence"], d.effects
    floor = d.how_far["noise_floor"]
    (w,) = [s for s in d.steps if s["effect"] == "weights" and str(s.get("step", "")).startswith("dropped")]
    assert floor <= w["own_rms"] < REFIT_SHARE * floor  # it owns a whole floor, not one and a half
    assert w["z"] >= 3 and w["delta_bic"] < 0  # it pays by the other rules


def test_at_bound_names_the_parameters_at_the_edge_of_their_form():
    dt = 1e-3
    top = F_MAX / dt
    assert at_bound("dynamics", {"dynamics": {"f_n": top, "zeta": 0.1}}, dt) == ["f_n"]
    assert at_bound("dynamics", {"dynamics": {"f_n": 0.5 * top, "zeta": 0.5}}, dt) == ["zeta"]
    assert at_bound("dynamics", {"dynamics": {"f_n": 0.5 * top, "zeta": 0.49}}, dt) == []
    assert at_bound("bandwidth", {"bandwidth": {"f_c": top}}, dt) == ["f_c"]
    assert at_bound("bandwidth", {"bandwidth": {"f_c": 100.0, "zeta": 0.5}}, dt) == ["zeta"]
    assert at_bound("bandwidth", {"bandwidth": {"f_c": 100.0, "zeta": 0.7}}, dt) == []
    assert at_bound("delay", {"delay": {"T": 2e-3}}, dt) == []
    assert at_bound("creep", {}, dt) == []


def test_a_rate_law_at_the_edge_of_its_contrast_is_at_bound():
    """``rate_contrast``: how much a law widens the slow moves as a share of the fast ones; within a
    tenth of ``RATE_CONTRAST`` it is at the edge of its form (``at_bound``), far from it not."""
    rates = (57.3, 838.9)  # the slow and fast rates of seed 68 [V/s]
    flat = {"widen_max": 8.0, "rate_scale": 86.0, "exponent": 0.8, "rate_tau": 0.0}  # near saturation
    steep = {"widen_max": 1.4, "rate_scale": 1400.0, "exponent": 0.87, "rate_tau": 0.0}  # a real law
    assert (1 - CONTRAST_EDGE) * RATE_CONTRAST <= rate_contrast(flat, rates) <= RATE_CONTRAST
    assert rate_contrast(steep, rates) < 0.2
    assert at_bound("rate_dependence", {"rate_dependence": flat}, 1e-3, rates) == ["contrast"]
    assert at_bound("rate_dependence", {"rate_dependence": steep}, 1e-3, rates) == []
    assert at_bound("rate_dependence", {"rate_dependence": flat}, 1e-3) == []  # no rates, no verdict


def test_an_asymmetry_whose_slope_zigzags_is_at_bound():
    """The dead zones' gains: one sign (a convex or concave map, as the truth rig's quadratic) or
    one change of sign (an S, as on the real DBO data) are inside the form; two changes (the slope
    falls, rises and falls again) are not, unless the odd one is under ``ZIGZAG_SHARE`` of the
    largest (it does not bend the map)."""
    lv = [2e-6, 4e-6, 6e-6]

    def edge(g):
        return at_bound("asymmetry", {"asymmetry": {"levels": lv, "gains": g}}, 1e-3)

    assert edge([0.0014, 0.0007, 0.0012]) == []  # the truth rig's quadratic
    assert edge([0.057, -0.020, -0.150]) == []  # DBO Model -> Test, first round
    assert edge([-0.138, 0.446, -0.354]) == ["gains"]  # another PI grid (seed 185)
    assert edge([0.01, -0.02, 0.01]) == ["gains"]
    assert edge([0.01, -0.0005, 0.01]) == []  # the odd one too small to bend the map
    assert ZIGZAG_SHARE == 0.1


def test_a_weight_error_is_not_a_zigzag_asymmetry():
    """Another PI grid (the weight-error null case of seed 185 of the truth rig): beside the weight
    refit three dead zones of gains -0.14, +0.45 and -0.35 (the map's slope falling, rising and
    falling by tens of per cent; the truth rig's quadratic asymmetry gives 0.0002-0.0035, all of one
    sign) took a quarter of what the refit at the model's thresholds leaves, and the report
    recording got 14 % worse with them. A map whose slope zigzags is no material's; it is at the
    edge of the form (``at_bound``) and refused."""
    opts = {"weights": 0.05}  # the bench's weight-error null case: another PI grid, bent 0.3 %
    d = _bench_case(opts, 185, ("weights", "asymmetry"))
    assert d.effects == ["weights"], d.effects
    (c,) = [c for c in d.candidates if c["effect"] == "asymmetry"]
    assert c.get("at_bound") == {"asymmetry": ["gains"]} and not c["accepted"]
    assert d.how_far["shrink"] > 0.4


def test_a_weight_error_is_not_a_rate_law_at_the_edge_of_its_contrast():
    """Another PI grid (seed 68 of the truth rig): beside the weight refit a rate law took up part of
    what the refit at the model's thresholds leaves (at every magnitude, and it transferred to the
    report trajectory), widening the slow moves half as much as the fast ones: the most a rate law
    may (``RATE_CONTRAST``), where the refinement stops. The rate laws the truth rig writes sit at
    0.08-0.15. Pressed against the edge of its form the law fits the grid's misfit, not a rate
    dependence (``at_bound``), and it is refused."""
    e = {"weights": 1.0}
    d = _bench_case(e, 68, ("weights", "rate_dependence"))
    assert d.effects == ["weights"], d.effects
    (c,) = [c for c in d.candidates if c["effect"] == "rate_dependence"]
    assert c.get("at_bound") == {"rate_dependence": ["contrast"]} and not c["accepted"]
    assert d.how_far["shrink"] > 0.5


def test_a_weight_error_is_not_a_creep_the_rests_contradict():
    """Another PI grid (seed 76 of the truth rig): beside the weight refit a creep (modes of 0.2 and
    0.8 s) took 7 % of what the refit at the model's thresholds leaves on the moves, in three of the
    four select blocks. Where the input rests every play operator is frozen, so that misfit is a
    constant there, and a creep relaxes: with it the residual at rest, about each rest's level,
    went from the floor to 28 floors. A creep that makes the rests worse fits the moves' misfit,
    not a creep, and it is refused (a real creep, at any magnitude, takes the rests toward the
    floor)."""
    e = {"weights": 0.4}
    d = _bench_case(e, 76, ("weights", "creep"))
    assert d.effects == ["weights"], d.effects
    (c,) = [c for c in d.candidates if c["effect"] == "creep"]
    rest = c["creep_at_rest"]
    assert c["creep_against_rests"] and not c["accepted"]
    assert rest["rms_after"] > 10 * rest["rms_before"] and rest["z"] < -100
    assert d.how_far["shrink"] > 0.5


def test_a_creep_takes_its_rests_toward_the_floor():
    """A real creep (the truth rig's log law or stretched exponential, seed 72, the weakest
    magnitude): with it the residual at rest falls, so the rule above leaves it in."""
    e = {"creep": 0.15}
    d = _bench_case(e, 72, ("weights", "creep"))
    assert d.effects == ["creep"], d.effects
    (c,) = [c for c in d.candidates if c["effect"] == "creep"]
    assert c["accepted"] and c["creep_at_rest"]["rms_after"] < c["creep_at_rest"]["rms_before"]
    assert d.how_far["shrink"] > 0.6


def test_a_resonance_at_the_top_frequency_is_not_taken():
    """A rate dependence and a 3.9-sample delay (seed 36 of the truth rig): beside both, a
    "resonance" at the top of the frequency grid (450 Hz at 1 kHz, ``F_MAX``) fitted what the two
    forms leave, owning about a floor, and was taken. Pressed against the edge of its form it is not
    a resonance (``at_bound``), and it is refused."""
    e = {"rate_dependence": 0.7, "delay": 0.7}
    cands = ("weights", "rate_dependence", "delay", "dynamics")
    d = _bench_case(e, 36, cands)
    assert {"rate_dependence", "delay"} <= set(d.effects) and "dynamics" not in d.effects, d.effects
    edge = [s for s in d.steps if s["effect"] == "dynamics" and s.get("at_bound")]
    assert edge and not any(s["accepted"] for s in edge)
    assert d.how_far["shrink"] > 0.9


def test_a_resonance_a_drift_masks_in_some_blocks_is_tried_with_it():
    """A 120 Hz resonance and a drift (seed 41 of the truth rig): the resonance alone closes 65 % of
    the gap, far more than any other, but loses the one select block the drift dominates; a creep
    that pays everywhere took the drift's place, and the resonance never got in (report shrink
    54 %). The one that closes most but falls short of the blocks is tried with each other one:
    with the drift it pays in every block."""
    e = {"dynamics": 0.7, "drift": 0.7}
    cands = ("weights", "creep", "dynamics", "drift")
    d = _bench_case(e, 41, cands, select_balanced=False)  # the blocks it was shaped on
    assert {"dynamics", "drift"} <= set(d.effects) and "creep" not in d.effects, d.effects
    (first,) = [c for c in d.candidates if c["effect"] == "dynamics"]
    assert first["short_of_blocks"] and not first["accepted"]  # the case the rule is for
    assert d.how_far["shrink"] > 0.8


def test_weight_refit_beside_an_effect_must_own_the_noise_floor():
    """An exponential drift (seed 0 of the truth rig): beside it a weight refit mends what is left of
    the drift's form on the fit trajectory (a better BIC) but owns less than the sensor noise of the
    select RMS, so it is not claimed beside the drift."""
    e = {"drift": 1.0}
    d = _bench_case(e, 0)
    assert d.effects == ["drift"] and d.verdict == "drift"
    (w,) = [s for s in d.steps if s["effect"] == "weights" and str(s.get("step", "")).startswith("dropped")]
    assert w["delta_bic"] < 0 and not w["accepted"]  # a better BIC, and still not claimed
    assert w["own_rms"] < d.how_far["noise_floor"]
    assert d.how_far["shrink"] > 0.85


def test_a_resonance_seen_through_a_fast_pole_is_one_effect():
    """The truth rig's resonance (60 Hz, seed 53) comes with the amplifier's pole at 2 kHz, above
    the 1 kHz sample rate: the record shows it only as a lag of 0.08 samples in the mode's phase.
    Fitted as a bare second-order section the resonance left 1.8 nm at a 1 nm floor, and a delay of
    0.08 ms came in beside it, a second effect that is not there. The resonance's form carries the
    fast pole (``Dynamics``' ``tau``, up to a pole at the sample rate: ``TAU_MAX``): one effect."""
    e = {"dynamics": 1.0}
    cands = ("weights", "dynamics", "delay")
    d = _bench_case(e, 53, cands)
    assert d.effects == ["dynamics"], d.effects
    (c,) = [c for c in d.candidates if c["effect"] == "dynamics"]
    pole = 1 / (2 * np.pi * 2000.0)  # the truth rig's amplifier pole [s]
    assert 0.7 * pole < c["params"]["tau"] < 1.3 * pole, c["params"]
    assert abs(c["params"]["f_n"] - 60.0) < 1.0
    beside = [s for s in d.steps if s["effect"] == "delay" and s.get("round", 0) >= 2]
    assert beside and not any(s["accepted"] for s in beside)
    assert d.how_far["shrink"] > 0.8


def test_beside_an_effect_still_at_rest_a_drift_owns_what_it_closes_there():
    """Another PI grid and a drift (seed 56 of the truth rig), with a rate law among the candidates:
    the drift pays alone, at rest (where no PI moves), before the grid is refitted; the grid's
    misfit is a constant at rest, so what the drift closes there is its own. Both are found, and a
    rate law, which closes some of the moves, is not."""
    e = {"weights": 0.7, "drift": 0.7}
    cands = ("weights", "thresholds", "drift", "rate_dependence")
    d = _bench_case(e, 56, cands)
    assert "drift" in d.effects and {"weights", "thresholds"} & set(d.effects), d.effects
    assert "rate_dependence" not in d.effects, d.effects
    (first,) = [s for s in d.steps if s["effect"] == "drift" and s.get("round") == 1]
    rest = first["trend_at_rest"]
    assert first["accepted"] and rest["pays"] and rest["rate_read_at_rest"]
    assert d.how_far["shrink"] > 0.9


def test_a_resonance_has_a_peak_a_sub_sample_delay_is_not_one():
    """A 0.75-sample delay (seed 28 of the truth rig): a second-order section at the old damping
    bound (0.707, no peak, 302 Hz) fitted it to 1.04 nm against the delay's 1.05 at a 1.02 nm floor
    and was taken. A resonance has a peak (``zeta <= 0.5``; a flatter low-pass is ``bandwidth``):
    at the bound it now fits worse than the delay, which is taken. (The same bound ended the
    resonance's mimicry of a 3.9-sample delay under creep, seed 1, within 2 % of its select RMS.)"""
    e = {"delay": 0.15}
    cands = ("weights", "delay", "dynamics")
    d = _bench_case(e, 28, cands)
    first = {c["effect"]: c for c in d.candidates}
    assert first["dynamics"]["params"]["zeta"] <= 0.5
    assert first["delay"]["rms_after"] < first["dynamics"]["rms_after"]
    assert d.verdict == "delay" and d.effects == ["delay"], d.effects


def test_a_trend_at_rest_moves_the_same_way_after_rising_and_falling_inputs():
    """``rests``: where the input is still (every play frozen) and which way the move into it went;
    a slow ramp is no rest. ``trend_at_rest``: a drift moves the residual the same way at every
    rest; a creep follows the move into the rest, noise does neither: neither pays."""
    from hil.diagnose.search import trend_at_rest
    from hil.diagnose.where import rests

    dt = 1e-3
    levels = [0.0, 100.0, 40.0, 160.0, 70.0]  # up, down, up, down
    slow = np.linspace(120.0, 120.5, 1500)  # then a slow ramp
    v = np.concatenate([np.full(1500, lv) for lv in levels] + [slow])
    t = np.arange(v.size) * dt
    found = rests(v, np.arange(v.size), tol=1e-3)
    assert [c for _, c in found] == [1, -1, 1, -1]  # the first (no move into it) and the ramp: none
    assert all(idx[0] >= 1500 * (k + 1) + 375 for k, (idx, _) in enumerate(found))  # first quarter out
    rng = np.random.default_rng(1)
    noise = 1e-9 * rng.standard_normal(v.size)
    rate = 2e-9  # m/s
    drift = rate * t + noise
    assert trend_at_rest(drift, t, found, rate)["pays"]
    assert not trend_at_rest(drift, t, found, -rate)["pays"]  # the other way: no
    creep = np.zeros(v.size)
    for idx, c in found:
        creep[idx] = c * rate * (t[idx] - t[idx[0]])
    assert not trend_at_rest(creep + noise, t, found, rate)["pays"]
    assert not trend_at_rest(noise, t, found, rate)["pays"]
    only_up = [(i, c) for i, c in found if c > 0]
    # rests of one kind: a creep moves them the way of the move too, but slows within each rest;
    # a drift keeps its rate there (``steady_one_kind``)
    one = trend_at_rest(drift, t, only_up, rate)
    assert one["pays"] and one["steady_one_kind"] and one["z_from_above"] is None
    slowing = np.zeros(v.size)
    for idx, c in found:
        since = t[idx] - (t[idx[0]] - 0.375)  # since the move: the rest's first quarter is left out
        slowing[idx] = c * rate * 0.4 * 6 * (1 - np.exp(-since / 0.4))  # 6x the drift's rate at first
    one = trend_at_rest(slowing + noise, t, only_up, rate)
    assert not one["pays"] and one["steady_one_kind"] is False
    assert not trend_at_rest(noise, t, only_up, rate)["pays"]
    assert not trend_at_rest(drift, t, only_up, -rate)["pays"]
    # a creep's slow tail: up after the rises, a little down after the falls, is split, a drift not
    tail = creep + 0.8 * np.where(creep != 0, np.abs(creep), 0.0) + noise
    assert trend_at_rest(tail, t, found, rate)["split"]
    assert not trend_at_rest(drift, t, found, rate)["split"]
    assert not trend_at_rest(drift, t, only_up, rate)["split"]  # one kind: nothing to compare
    # ``AtRest``: the mean of the two kinds' slopes, linear in the record: a drift's rate, a
    # creep's (opposite ways after rising and falling inputs) cancels
    from hil.diagnose.where import AtRest

    at = AtRest(t, found)
    assert at.both and not AtRest(t, only_up).both
    b, se = at.trend(drift[at.rows])
    assert abs(b - rate) < 3 * se and se < 0.1 * rate
    assert abs(at.slope(creep[at.rows])) < 1e-6 * rate
    cols = np.column_stack([drift, creep, noise])[at.rows]
    assert np.allclose(
        at.slope(cols), [at.slope(drift[at.rows]), at.slope(creep[at.rows]), at.slope(noise[at.rows])]
    )


def test_a_drift_at_rests_of_one_kind_is_read_there_when_steady():
    """Weights + drift of seed 37 of the truth rig: another PI grid leaves 180 nm after any refit,
    the drift is about 25 nm, and every rest is reached from below. The joint fit's ramp took up
    the loop's misfit (its rate the wrong way), and with one kind of rest the rests could not tell
    the drift from a creep, so only the weights were found. A creep slows within each rest, a drift
    does not: steady at rests of one kind, the drift's rate is read there and it pays."""
    e = {"weights": 0.7, "drift": 0.7}
    cands = ("weights", "thresholds", "drift", "creep")  # the grid's misfit refitted as a grid
    d = _bench_case(e, 37, cands)
    assert "drift" in d.effects and {"weights", "thresholds"} & set(d.effects), d.effects
    (row,) = [s for s in d.steps if s["effect"] == "drift" and s.get("chosen")]
    rest = row["trend_at_rest"]
    assert rest["z_from_above"] is None and rest["steady_one_kind"] and rest["rate_read_at_rest"]
    (c,) = [c for c in d.contributions if c["effect"] == "drift"]
    assert c["params"]["rate"] > 0  # the truth rig's drift rises


@pytest.mark.xfail(
    strict=True,
    reason="issue 31: a known miss since the drift's degree is chosen by the data: the log-law "
    "creep's tail past the longest relaxation time (seed 48) is taken by a curved drift, which the "
    "rests of one kind cannot tell from it (creep + drift, report shrink 0.92)",
)
def test_beside_a_creep_a_drift_must_show_at_rest():
    """The strongest log-law creep (seed 48 of the truth rig) keeps rising past the creep
    candidate's longest relaxation time (a quarter of the record); on the moves a ramp took that
    tail up beside the creep (46 standard errors, every select block), and the verdict was creep
    and a drift that is not there. At rest the tail slows, as a creep does: beside a creep a drift
    must show at rest, and this one does not."""
    e = {"creep": 1.0}
    cands = ("weights", "creep", "drift")
    d = _bench_case(e, 48, cands)
    assert "drift" not in d.effects and "creep" in d.effects, d.effects
    refused = [s for s in d.steps if s["effect"] == "drift" and s.get("beside_creep_not_at_rest")]
    assert refused and not any(s["accepted"] for s in refused)
    assert any(s["z"] >= 3 and s["delta_bic"] < 0 for s in refused)  # it pays on the moves
    assert d.how_far["shrink"] > 0.9


def test_beside_a_creep_that_was_the_drifts_mimic_the_drift_need_not_show_at_rest(monkeypatch):
    """A resonance and a drift (seed 63 of the truth rig): alone, a creep (relaxation modes up to a
    quarter of the record) fitted the exponential drift a little better than the ramp and came in
    first; beside it the drift and the resonance as one step took the select RMS from 2.2 nm to
    the floor, but the rests no longer showed the drift (the creep had taken their trend), and the
    rule that beside a creep a drift must show at rest refused them: the verdict was the creep
    alone (report shrink 45 %). With the drift in, the creep no longer pays: it was the drift's
    mimic, so the rule does not hold, and the elimination drops the creep. (Since, that creep makes
    the rests worse, 4.9 standard errors, and is refused before it comes in: the drift comes first.
    The creep's rule at rest is taken off here, so the case this rule was shaped on stays the
    case.)"""
    import hil.diagnose.search as search_module

    e = {"dynamics": 0.7, "drift": 0.7}
    cands = ("weights", "creep", "dynamics", "drift")
    fit, val = _rec(e, seed=63, duration=12.0), _rec(e, seed=63, duration=12.0, traj=563)
    d = diagnose(fit, MODEL, val, candidates=cands, select_balanced=False)  # the blocks it was shaped on
    assert set(d.effects) == {"drift", "dynamics"}, d.effects
    (c,) = [c for c in d.candidates if c["effect"] == "creep"]
    assert c.get("creep_against_rests") and d.steps[0]["effect"] == "drift"
    monkeypatch.setattr(search_module, "CREEP_REST_Z", math.inf)  # no creep is refused at rest
    d = diagnose(fit, MODEL, val, candidates=cands, select_balanced=False)
    assert set(d.effects) == {"drift", "dynamics"}, d.effects
    assert d.steps[0]["effect"] == "creep" and d.steps[0].get("chosen")  # the case the rule is for
    assert any(s["effect"] == "creep" and str(s.get("step", "")).startswith("dropped") for s in d.steps)
    assert d.how_far["shrink"] > 0.8


@pytest.mark.xfail(
    strict=True,
    reason="issue 31: a known miss: beside the grid's misfit (seed 1, tens of nm after any refit) "
    "the rests split by the direction they are reached from and the drift's rate does not pay there",
)
def test_a_drift_under_a_misfit_of_the_hysteresis_form_is_found_at_rest():
    """The rig's PI on another threshold grid and a drift (seed 1): after the refit a misfit of
    tens of nm is left, but the drift moves the residual at rest the same way after rising and
    falling inputs."""
    cands = ("weights", "thresholds", "drift", "creep")
    e = {"weights": 0.7, "drift": 0.7}
    d = _bench_case(e, 1, cands)
    assert "drift" in d.effects, d.effects


def test_a_misfit_of_the_hysteresis_form_alone_shows_no_drift_at_rest():
    """The rig's PI on another threshold grid, no drift (seed 1): tens of nm of loop misfit are
    left after a weight refit, and a ramp fitted beside the weights closes some of it on the moves;
    at rest nothing moves, so no drift is found."""
    cands = ("weights", "thresholds", "drift", "creep")
    d = _bench_case({"weights": 0.7}, 1, cands)
    assert "drift" not in d.effects and {"weights", "thresholds"} & set(d.effects), d.effects
    drifts = [s for s in d.steps if s["effect"] == "drift"]
    assert drifts and not any(s["accepted"] or s["trend_at_rest"]["pays"] for s in drifts)


def test_a_drift_the_rests_show_pays_where_the_loops_misfit_hides_it_on_the_moves():
    """Seed 2 of the truth rig's weights + drift: about 100 nm of loop misfit after the weight
    refit, against the drift's 20 nm. Read at rest the drift closes most of the gap there, but the
    weights refitted beside it trade some misfit from the fit blocks to the select ones: on the
    moves the select RMS gets worse (by 25 standard errors). Where no PI moves, the drift is what
    the rests show, both ways, so it pays there alone (the code before refused it)."""
    e = {"weights": 0.7, "drift": 0.7}
    cands = ("weights", "drift", "creep")
    d = _bench_case(e, 2, cands)
    assert set(d.effects) == {"weights", "drift"}, d.effects
    (step,) = [s for s in d.steps if s.get("chosen") and s["effect"] == "drift"]
    rest = step["trend_at_rest"]
    assert step["z"] < 0 and rest["pays"] and rest["rate_read_at_rest"] and rest["gap_closed"] > 0.3


def test_a_creeps_slow_tail_is_no_drift():
    """A log-law creep (seed 30 of the truth rig, with an asymmetry) keeps rising past the longest
    relaxation time of the creep candidate; on the moves a ramp takes that tail up (it closed 62 %
    of the gap), but at rest the residual rises after the rises and falls after the falls: a creep
    follows the move into the rest. The drift is refused (the code before took it, and the report
    recording was 34 % worse with it)."""
    e = {"asymmetry": 0.7, "creep": 0.7}
    cands = ("weights", "drift", "creep", "asymmetry")
    d = _bench_case(e, 30, cands)
    assert "drift" not in d.effects and {"creep", "asymmetry"} <= set(d.effects), d.effects
    split = [s for s in d.steps if s["effect"] == "drift" and s.get("trend_at_rest", {}).get("split")]
    assert split and not any(s["accepted"] for s in split)


def test_a_drift_the_loops_misfit_hides_is_read_where_the_input_rests():
    """A PI at other thresholds with its weights bent (a play recursion written here) and a slow
    thermal drift of another form than a ramp (a sine of 120 s period, rising 3.1 to 2.5 nm/s over
    the record): after the weight refit about 220 nm of loop misfit is left, against the drift's
    30 nm. Fitted jointly with the weights the ramp takes part of the misfit (on the old code
    8.3 nm/s, and refused: it closed 2 % of the gap). Read at rest, where no PI of any grid moves,
    it is the truth's rate, and there it closes most of the gap: the drift is found beside the
    grid's error."""
    from firmware_sim.truth_rig import excitation

    r0 = np.asarray(MODEL.thresholds, float)
    r = np.sort(np.concatenate([r0, r0 + 0.4 * (r0[1] - r0[0])]))
    w = np.repeat(np.asarray(MODEL.weights, float) / 2, 2) * (1 + 0.3 * np.cos(np.arange(2 * r0.size)))
    rng = np.random.default_rng(3)

    def record(traj: int) -> Recording:
        t, u = excitation(12.0, 1e-3, traj, MODEL.amplifier.v_max)
        y = _pi(u, r, w) + 60e-9 * np.sin(2 * np.pi * t / 120.0) + 1e-9 * rng.standard_normal(t.size)
        return Recording({"t": t, "u": u, "y": y}, {}, "grid + thermal drift")

    cands = ("weights", "thresholds", "drift", "creep")  # the loop's and the slow candidates: lean
    d = diagnose(record(8), MODEL, record(508), candidates=cands)
    assert "drift" in d.effects and {"weights", "thresholds"} & set(d.effects), d.effects
    (step,) = [s for s in d.steps if s.get("chosen") and s["effect"] == "drift"]
    assert 2.3e-9 < step["params"]["rate"] < 3.4e-9, step["params"]
    rest = step["trend_at_rest"]
    assert rest["pays"] and rest["gap_closed"] > 0.3  # read at rest, where no PI of any grid moves


def _lagged(poles_hz: list[complex], traj: int, seed: int) -> Recording:
    """The model's PI (a play recursion written here) behind a continuous low-pass given by its
    poles [Hz] (a transfer function simulated by ``scipy.signal.lsim``), on the truth rig's
    excitation ``traj``."""
    from firmware_sim.truth_rig import excitation

    t, u = excitation(12.0, 1e-3, traj, MODEL.amplifier.v_max)
    return _lagged_u(poles_hz, t, u, seed)


def _lagged_u(poles_hz: list[complex], t: np.ndarray, u: np.ndarray, seed: int) -> Recording:
    from scipy.signal import lsim

    r, w = np.asarray(MODEL.thresholds, float), np.asarray(MODEL.weights, float)
    den = np.real(np.poly(2 * np.pi * np.asarray(poles_hz)))
    _, v, _ = lsim(([den[-1]], den), u - u[0], t)
    y = _pi(v + u[0], r, w) + 1e-9 * np.random.default_rng(seed).standard_normal(t.size)
    return Recording({"t": t, "u": u, "y": y}, {}, f"poles at {poles_hz} Hz")


def _real_poles(params: dict) -> list[float]:
    """The real poles [Hz] of a fitted second-order low-pass (``zeta >= 1``)."""
    f, z = params["f_c"], params["zeta"]
    return sorted(f * (z + s * np.sqrt(z * z - 1)) for s in (-1, 1))


def test_an_amplifier_of_two_poles_is_its_bandwidth_of_second_order():
    """The output stage and its driver: real poles at 60 and 360 Hz. With one pole that responds
    within the sample (the code before), a rate law linear in a smoothed rate took the lag left
    over, and the verdict on this truth was ``rate_dependence``. The second order pays on the
    select samples and its poles come back near the truth's, in the augmented model file too."""
    d = diagnose(_lagged([-60.0, -360.0], 8, 2), MODEL, _lagged([-60.0, -360.0], 508, 3))
    assert d.effects == ["bandwidth"], d.effects
    assert d.how_far["shrink"] > 0.95
    params = d.contributions[0]["params"]
    assert set(params) == {"f_c", "zeta"} and params["zeta"] > 1.0, params
    slow, fast = _real_poles(params)
    assert 50.0 < slow < 72.0 and 250.0 < fast < 500.0, (slow, fast)
    amp = d.model.amplifier
    assert (amp.bandwidth, amp.damping) == (params["f_c"], params["zeta"])


def test_an_output_stage_with_a_complex_pair_and_a_third_pole_is_its_bandwidth():
    """A damped complex pair (90 Hz, zeta 0.75) and a driver's pole at 900 Hz: three poles, which
    the candidate (at most two) approximates; it is still the bandwidth, of second order, near
    the pair's frequency, and nothing else is taken beside it."""
    z, f = 0.75, 90.0
    pair = [f * (-z + s * 1j * np.sqrt(1 - z * z)) for s in (1, -1)]
    d = diagnose(_lagged([*pair, -900.0], 9, 6), MODEL, _lagged([*pair, -900.0], 509, 7))
    assert d.effects == ["bandwidth"], d.effects
    assert d.how_far["shrink"] > 0.9
    params = d.contributions[0]["params"]
    assert "zeta" in params and 70.0 < params["f_c"] < 100.0, params


def test_an_amplifier_of_one_pole_is_one_pole():
    """A single continuous pole (150 Hz): the second order does not pay beside it, so the form
    stays of one parameter (a second fitted to the noise would also lose to a delay's one by
    parsimony), at the truth's frequency."""
    d = diagnose(_lagged([-150.0], 9, 4), MODEL, _lagged([-150.0], 509, 5))
    assert d.effects == ["bandwidth"], d.effects
    params = d.contributions[0]["params"]
    assert set(params) == {"f_c"} and 135.0 < params["f_c"] < 165.0, params
    assert d.model.amplifier.damping == 0.0


def test_the_rows_of_missed_ticks_are_put_back_and_play_no_role():
    """A loop recording (``y_lag_samples`` in its sidecar) whose loop missed ticks has no rows for
    them; the node held its command. They are put back (``u`` held, ``y`` interpolated) and left
    out of every role; any other recording with such gaps, or gaps too long or too many, is
    refused as before."""
    from hil.diagnose.roles import MAX_MISSED_RUN, check_recording, fill_missed_ticks

    n = 2000
    t = np.arange(n) * 1e-3
    u, y = np.sin(t * 40.0) + 2.0, np.cos(t * 40.0) * 1e-7
    keep = np.ones(n, bool)
    keep[[50, 51, 200]] = False  # two ticks missed, then one
    keep[300 : 300 + 10] = False  # a 10 ms stall
    cols = {"t": t[keep], "u": u[keep], "y": y[keep]}
    rec, filled = fill_missed_ticks(Recording(dict(cols), {"y_lag_samples": 1}, "loop.csv"))
    assert np.flatnonzero(filled).tolist() == [50, 51, 200, *range(300, 310)]
    np.testing.assert_allclose(rec.t, t, atol=1e-12)
    assert rec.u[50] == rec.u[51] == u[49] and rec.u[300] == rec.u[309] == u[299]  # held
    np.testing.assert_array_equal(rec.y[~filled], y[keep])
    assert "13 missed ticks filled in" in rec.notes[-1]
    check_recording(rec, MODEL)  # evenly sampled now
    roles = make_roles(rec.t, 0.0).without(filled)
    used = np.concatenate([roles.fit, roles.select, roles.report])
    assert not filled[used].any() and used.size == n - 13
    # not a loop recording: as it is, and refused
    other, none = fill_missed_ticks(Recording(dict(cols), {}, "other.csv"))
    assert other.t.size == keep.sum() and not none.any()
    with pytest.raises(DiagnosisError, match="uneven sampling or a gap"):
        check_recording(other, MODEL)
    # a gap longer than MAX_MISSED_RUN ticks, or more than 1 % of the rows: as it is
    long = keep.copy()
    long[100 : 100 + MAX_MISSED_RUN + 1] = False
    many = np.random.default_rng(1).random(n) > 0.05
    for k in (long, many):
        r, f = fill_missed_ticks(Recording({"t": t[k], "u": u[k], "y": y[k]}, {"y_lag_samples": 1}, "x"))
        assert r.t.size == k.sum() and not f.any()


def test_a_loop_recording_with_missed_ticks_is_diagnosed_as_without_them():
    """An amplifier's pole (150 Hz) recorded as a loop would with 30 ticks missed, the node holding
    its command over each: the same verdict and pole as the recording of every tick, and the rows
    put back counted in the JSON's roles. Before, such a recording was refused (uneven sampling)."""
    from firmware_sim.truth_rig import excitation

    t, u = excitation(8.0, 1e-3, 11, MODEL.amplifier.v_max)
    missed = np.zeros(t.size, bool)
    missed[np.random.default_rng(3).choice(np.arange(1000, t.size - 10), 30, replace=False)] = True
    for k in np.flatnonzero(missed):  # the node held the last command over the missed tick
        u[k] = u[k - 1]
    whole = _lagged_u([-150.0], t, u, 8)
    whole.meta["y_lag_samples"] = 0
    gappy = Recording({k: v[~missed] for k, v in whole.columns.items()}, {"y_lag_samples": 0}, "gappy")
    d_whole, d_gappy = diagnose(whole, MODEL), diagnose(gappy, MODEL)
    assert d_gappy.effects == d_whole.effects == ["bandwidth"], (d_gappy.effects, d_whole.effects)
    f_whole, f_gappy = (d.contributions[0]["params"]["f_c"] for d in (d_whole, d_gappy))
    assert abs(f_gappy - f_whole) < 0.02 * f_whole and 135.0 < f_gappy < 165.0
    assert d_gappy.roles["missed_ticks_filled"] == {"recording": 30}
    assert d_whole.roles["missed_ticks_filled"] == {"recording": 0}


def test_a_loop_recordings_stale_ticks_play_no_role():
    """Stale ticks (the ``fresh`` column 0: the encoder frame did not come, ``y`` is the last one
    held) are left out of every role, as ``hil identify`` leaves them out: the pole comes back as
    from the recording without them. Held ``y`` at a moving input is an error of the recording,
    not of the actuator (a cross-process run with 47 of them was called a delay)."""
    from firmware_sim.truth_rig import excitation

    t, u = excitation(8.0, 1e-3, 12, MODEL.amplifier.v_max)
    clean = _lagged_u([-150.0], t, u, 9)
    stale = np.zeros(t.size, bool)
    stale[np.random.default_rng(4).choice(np.arange(1000, t.size), 60, replace=False)] = True
    y = clean.y.copy()
    for k in np.flatnonzero(stale):
        y[k] = y[k - 1]  # held
    cols = {"t": t, "u": u, "y": y, "fresh": (~stale).astype(float)}
    d = diagnose(Recording(cols, {"y_lag_samples": 0}, "stale"), MODEL)
    d_clean = diagnose(clean, MODEL)
    assert d.roles["stale_ticks_left_out"] == {"recording": 60}
    assert d.effects == d_clean.effects == ["bandwidth"], (d.effects, d_clean.effects)
    f, f_clean = (x.contributions[0]["params"]["f_c"] for x in (d, d_clean))
    assert abs(f - f_clean) < 0.02 * f_clean


def test_a_weight_the_fit_data_never_move_stays_the_models():
    """An input that never reaches the top threshold leaves that operator at rest: its weight is
    not identified there, and the refit (at either ridge) keeps the model's, so the corrected model
    still holds on a recording that does reach it. The truth: the model's PI with its weights bent
    by 20 %, as a play recursion written here."""
    from hil.diagnose.fit import Chain, Problem

    r, w0 = np.asarray(MODEL.thresholds, float), np.asarray(MODEL.weights, float)
    top = r[-1]
    t = np.arange(6000) * 1e-3
    u = 0.9 * top * (0.5 - 0.5 * np.cos(2 * np.pi * 1.5 * t)) * np.minimum(1.0, t / 0.3)
    chain = Chain(MODEL, t, u)
    assert chain.v.max() < top  # the top operator never moves
    w_true = w0 * (1 + 0.2 * np.cos(np.arange(r.size)))
    y = _pi(chain.v, r, w_true)
    prob = Problem(chain, y, w0)
    rows = np.arange(t.size)
    for ridge in (0.0, 1e-3):
        fit = prob.solve(frozenset({"weights"}), {}, rows, ridge=ridge)
        assert fit.weights[-1] == pytest.approx(w0[-1], rel=1e-9), ridge
        np.testing.assert_allclose(fit.weights[:-1], w_true[:-1], rtol=0.02)  # the others refitted
    assert fit.n_params == r.size - 1  # the unmoved weight is not counted as a parameter


def test_a_loop_on_another_threshold_grid_is_named_thresholds_not_a_rate_dependence():
    """A loop whose knees lie between the model's (a PI at other thresholds, as a play recursion
    written here) is a threshold grid the model lacks: the ``thresholds`` candidate (a denser grid,
    the model's own thresholds in it, weights refitted) is the verdict and closes the other
    recording's gap, where the weights' refit at the model's thresholds closed a quarter of it.
    A rate law saturated at every recorded rate shifts every moving threshold alike, which fits that
    grid's misfit on one trajectory and does not transfer to another: a rate law must widen the
    slow moves of the recording at most half as much as the fast ones."""
    from firmware_sim.truth_rig import excitation
    from hil.diagnose.fit import RATE_CONTRAST, recorded_rates

    r0 = np.asarray(MODEL.thresholds, float)
    step = r0[1] - r0[0]
    r = np.sort(np.concatenate([r0, r0 + 0.4 * step]))  # twice the operators, knees off the grid
    w = np.repeat(np.asarray(MODEL.weights, float) / 2, 2)
    rng = np.random.default_rng(7)

    def record(traj: int) -> Recording:
        t, u = excitation(10.0, 1e-3, traj, MODEL.amplifier.v_max)
        y = _pi(u, r, w)
        return Recording({"t": t, "u": u, "y": y + 1e-9 * rng.standard_normal(t.size)}, {}, "grid")

    fit_rec = record(4)
    cands = ("weights", "thresholds", "rate_dependence", "creep", "drift")  # the loop's and its mimics
    d = diagnose(fit_rec, MODEL, record(504), candidates=cands)
    assert d.verdict == "thresholds", (d.verdict, d.effects)
    assert d.how_far["shrink"] > 0.6 and d.transfers is True
    grid = d.model.thresholds
    assert len(grid) > len(r0) and set(MODEL.thresholds) <= set(grid)
    (rd,) = [c for c in d.candidates if c["effect"] == "rate_dependence"]
    p = rd["params"]
    slow, fast = recorded_rates(fit_rec.u, 1e-3)

    def hill(x: float) -> float:
        a = (x / p["rate_scale"]) ** p["exponent"]
        return a / (1 + a)

    assert hill(slow) <= RATE_CONTRAST * hill(fast) + 1e-12, p


def test_a_one_operator_model_of_a_creep_free_loop_is_a_threshold_grid_not_a_creep(tmp_path, capsys):
    """Issue 32, item 12: ``hil identify --n 1`` on a simulated creep-free triangle gives a model with
    no hysteresis (one play at threshold 0: a gain). Without a candidate for the missing grid the
    creep's relaxation modes, which lag a triangle into a loop, took the verdict (no rest in a
    triangle to contradict them). The denser grid explains the loop to the floor."""
    rec = tmp_path / "run.csv"
    assert main(["run", "--record", str(rec), "--duration", "4"]) == 0
    one = tmp_path / "one.toml"
    assert main(["identify", str(rec), "--n", "1", "--out", str(one)]) == 0
    capsys.readouterr()
    out = tmp_path / "d.json"
    assert (
        main(
            [
                "diagnose",
                str(rec),
                "--model",
                str(one),
                "--json",
                str(out),
                "--model-out",
                str(tmp_path / "a.toml"),
            ]
        )
        == 0
    )
    doc = json.loads(out.read_text())
    assert doc["verdict"] == "thresholds" and "creep" not in doc["effects"], doc["effects"]
    assert doc["how_far"]["shrink"] > 0.9 and doc["transfers"] is True
    assert "transfers: yes" in capsys.readouterr().out


def test_the_weights_refit_may_trade_error_between_parts_of_the_loop():
    """The truth rig's weight error runs its own PI grid (twice the operators): refitted at the
    model's four thresholds the loop improves a lot in two select blocks and loses a little in the
    other two. That is a re-identification of the whole loop, not a shape fitted to some blocks:
    the weights' refit pays in half the blocks (any effect in three of four), so the verdict is a
    refit of the loop, not ``unexplained``: the weights', or the denser grid of ``thresholds``,
    which is what the truth rig's weight error is (another PI grid)."""
    e = {"weights": 0.15}
    cands = ("weights", "thresholds", "drift", "creep", "asymmetry")  # the loop's and the slow ones
    d = _bench_case(e, 4, cands, select_balanced=False)  # the blocks it was shaped on
    w = d.candidates[0]
    assert w["effect"] == "weights" and w["of"] == "nominal"
    paying, seen = map(int, w["select_blocks_paying"].split("/"))
    assert paying < 0.75 * seen <= seen <= 2 * paying  # the case the rule is for
    assert w["accepted"] and d.verdict in ("weights", "thresholds"), (d.verdict, d.effects)
    assert d.how_far["shrink"] > 0.3


def test_a_weak_resonance_just_above_the_floor_is_kept():
    """A resonance that shows only in the transients of the truth rig's steps leaves the nominal
    model's select RMS within ``AT_FLOOR`` of the noise floor, yet the resonance closes most of
    that gap at many standard errors: the backward elimination keeps it (``Z_AT_FLOOR``), where
    before "the rest is at the noise floor" dropped it and the verdict was ``none``."""
    e = {"dynamics": 0.4}
    d = _bench_case(e, 9, select_balanced=False)  # the blocks it was shaped on
    floor = d.how_far["noise_floor"]
    assert d.candidates[0]["rms_before"] <= AT_FLOOR * floor  # the case the rule is for
    assert d.verdict == "dynamics", (d.verdict, d.effects)
    assert d.how_far["shrink"] > 0.2


def test_a_recording_at_one_rate_has_no_rate_dependence_candidate():
    """A triangle wave moves at one rate: no rate law varies over it, so the rate candidate is
    reported as not fitted (its reason named) and the rest of the diagnosis goes on (the truth
    here is the model's PI, as a play recursion, and white noise: nothing to find)."""
    r, w = np.asarray(MODEL.thresholds, float), np.asarray(MODEL.weights, float)
    t = np.arange(4000) * 1e-3
    u = 200.0 * (1 - np.abs(2 * ((t * 2.0) % 1.0) - 1))  # 800 V/s up and down
    y = _pi(u, r, w) + 1e-9 * np.random.default_rng(3).standard_normal(t.size)
    d = diagnose(Recording({"t": t, "u": u, "y": y}, {}, "triangle"), MODEL)
    (rd,) = [c for c in d.candidates if c["effect"] == "rate_dependence"]
    assert "one rate" in rd["error"]
    assert d.verdict == "none" and d.effects == [], (d.verdict, d.effects)


def test_a_drift_the_rests_show_may_not_cost_the_moves_more_than_it_closes_there():
    """Slow sensor noise (an AR(1) of 3 nm, 0.3 s; the null case of seed 196 of the truth rig)
    moved the three rests of the fit recording alike, at 3.9 and 4.6 standard errors: a "drift" of
    9.7 nm/s read at rest, which closed 42 % of the gap there and opened the select gap seven times
    over (3.2 -> 23 nm), and was taken (report 3.1 -> 33 nm). A drift the rests show may cost the
    moves some of their gap (the weights trade the loop's misfit between blocks: 2 % on the cases
    the rule was made for) but not a larger share than it closes at rest."""
    cands = ("weights", "drift")
    d = _bench_case({}, 196, cands, coloured=3e-9)
    (c,) = [c for c in d.candidates if c["effect"] == "drift"]
    rest = c["trend_at_rest"]
    assert rest["pays"] and rest["gap_closed"] >= 0.05 and rest["moves_pay_for_it"], rest
    assert c["gap_closed"] < -1.0 and not c["accepted"], c
    assert d.verdict == "none" and d.effects == [], d.effects
    assert d.how_far["rms_after"] < 1.2 * d.how_far["rms_before"]


def test_effects_the_recording_cannot_tell_apart_are_said():
    """A delay of a fraction of a sample and the amplifier's low-pass fit a smooth recording alike
    (an outside tester: a 0.6-sample delay called a 266 Hz bandwidth, 0.1 % apart, and nothing said
    so). The step taken lists those that explained the select data as well (``as_well``) and the
    CLI says the recording cannot tell them apart; where one is clearly better, nothing is said."""
    from hil.cli.diagnose import alike_notes

    cands = ("weights", "delay", "bandwidth")
    e = {"delay": 0.15}
    d = _bench_case(e, 0, cands)
    (step,) = [s for s in d.steps if s.get("chosen")]
    assert step["effect"] == "delay" and step["as_well"] == ["bandwidth"], step
    (note,) = alike_notes(d.steps, d.effects)
    assert "delay was taken, but bandwidth explained the select data as well" in note
    e = {"delay": 0.4}
    d = _bench_case(e, 96, cands)
    assert d.effects == ["delay"] and alike_notes(d.steps, d.effects) == []


def test_an_augmented_model_diagnosed_again_is_said_not_comparable(tmp_path, capsys):
    """An augmented model carries its effects; diagnosed again its candidates' weights are solved on
    the bare PI without them (an outside tester: a weight refit read 5.6 nm beside a nominal of
    1.5 nm), so the command says so; against the bare model it says nothing of the kind."""
    fit = _csv(tmp_path / "fit.csv", _rec({"creep": 1.0}, seed=3, duration=4.0))
    aug = tmp_path / "aug.toml"
    assert main(["diagnose", str(fit), "--model", str(DEFAULT_MODEL), "--model-out", str(aug)]) == 0
    assert "the model carries effects" not in capsys.readouterr().out
    assert "[effects.creep]" in aug.read_text()
    args = ["diagnose", str(fit), "--model", str(aug), "--model-out", str(tmp_path / "again.toml")]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "note: the model carries effects (creep)" in out and "before it was augmented" in out


def test_an_augmented_model_worse_on_the_report_data_is_said():
    """The report data took no part in any choice, so a model worse there than the one given is
    said plainly (a weight refit that took up a remanent state on a staircase missed the other
    recording by 300 nm, against 1.4 nm before, and the command printed only the figures)."""
    from hil.cli.diagnose import worse_notes

    hf = {"rms_before": 1.39e-9, "rms_after": 3.15e-7}
    (note,) = worse_notes(hf, validated=True)
    assert "on the --validate recording the augmented model is worse" in note and "3.15e-07 m" in note
    assert "held-out final block" in worse_notes(hf, validated=False)[0]
    assert worse_notes({"rms_before": 3.15e-7, "rms_after": 1.39e-9}, validated=True) == []
    assert worse_notes({"rms_before": 1e-9, "rms_after": 1e-9}, validated=True) == []


def test_select_blocks_move_to_see_the_inputs_fast_changes():
    """``balanced_starts``: a sine's select blocks stay where ``make_roles`` puts them; on steps and
    dwells a block that holds no step is moved, within its quarter, to one that holds its share; a
    flat input gives the starts back. Only the input decides."""
    n, length, blocks = 8000, 500, 4
    starts = [int(round((j + 0.5) * n / blocks - length / 2)) for j in range(blocks)]
    k = np.arange(n)
    sine = np.sin(2 * np.pi * k / 1000)
    assert balanced_starts(sine, starts, length, blocks) == starts
    assert balanced_starts(np.ones(n), starts, length, blocks) == starts
    steps = np.repeat(np.arange(n // 400) % 2, 400).astype(float)  # a step every 400 rows
    steps[: n // 2] = np.repeat(np.arange(n // 4000) % 2, 2000)  # first half: every 2000
    moved = balanced_starts(steps, starts, length, blocks)
    for j, (s0, s1) in enumerate(zip(starts, moved, strict=True)):
        a = np.diff(steps[s1 - 1 : s1 + length + 1], 2) ** 2  # centred on the block's rows
        assert j * n // blocks <= s1 and s1 + length <= (j + 1) * n // blocks
        if j < 2:  # the slow half: blocks at the centre of a dwell move onto a step
            assert s1 != s0 and a.sum() > 0
        else:  # a step every 400 rows: every block of 500 already holds its share
            assert s1 == s0
    t = k * 1e-3
    r = make_roles(t, 0.0, t, balance_on=steps)
    assert [int(b[0]) for b in r.select_blocks] == moved


def test_a_resonance_the_steps_ring_is_seen_by_select_blocks_moved_onto_them():
    """A 120 Hz resonance beside an encoder error (seed 108 of the truth rig, the case the moved
    blocks were shaped on): at fixed places three of the four select blocks fall on dwells and
    slow moves, the resonance owns 0.62 of the floor there and is lost (report shrink 0.48). Moved
    onto their share of the input's fast changes (``balanced_starts``), the blocks see the steps
    that ring the mode: both effects are found and the other trajectory shrinks far more."""
    e = {"dynamics": 0.7, "encoder_error": 0.7}
    fixed = _bench_case(e, 108, select_balanced=False)
    moved = _bench_case(e, 108)
    assert "dynamics" not in fixed.effects, fixed.effects  # the case the layout is for
    assert fixed.roles["select"]["t_spans"] != moved.roles["select"]["t_spans"]
    assert {"dynamics", "encoder_error"} <= set(moved.effects), moved.effects
    (c,) = [c for c in moved.contributions if c["effect"] == "dynamics"]
    assert c["own_select_rms"] > moved.how_far["noise_floor"]
    assert moved.how_far["shrink"] > fixed.how_far["shrink"] + 0.2


def test_slow_noise_is_no_weight_error_when_the_refit_closes_as_much_of_its_rolls(monkeypatch):
    """Coloured sensor noise three times the white floor (null case of seed 230 of the truth rig):
    the weights' refit from the nominal closes 35 % of the select gap in every block at 78 standard
    errors and a better BIC, and the report recording of another trajectory gets 31 % worse. The
    same refit on the nominal's residual rolled in time (its colour kept, its tie to the input cut)
    closes as much on one roll of ``ROLLS``: chance, not a weight error. A weight error beats all of
    its rolls."""
    import hil.diagnose.search as search_module

    opts = {"coloured": 3e-9}
    fit, val = _rec({}, seed=230, duration=12.0, **opts), _rec({}, seed=230, duration=12.0, traj=730, **opts)
    d = diagnose(fit, MODEL, val)
    assert d.effects == [], d.effects
    w = d.candidates[0]
    assert w["effect"] == "weights" and w["not_beyond_its_rolls"]
    assert w["z"] > 10 and w["delta_bic"] < 0 and w["gap_closed"] <= w["rolled_gap_closed_max"]
    monkeypatch.setattr(search_module, "ROLLS", 0)  # no rolls: the case the rule is for
    # a refit of the loop takes the noise (the weights', or the denser grid's, held to the rule too)
    loop_refits = ("weights", "thresholds")
    assert diagnose(fit, MODEL, val, candidates=loop_refits).effects in (["weights"], ["thresholds"])


def test_a_weight_error_beats_all_of_its_rolls():
    """The truth rig's weight error (another PI grid, seed 4): the refit closes far more of the
    select gap than it does on any roll of the residual in time."""
    d = _bench_case({"weights": 0.15}, 4, ("weights", "thresholds", "drift", "creep"))
    w = d.candidates[0]
    assert d.verdict in ("weights", "thresholds") and w["gap_closed"] > w["rolled_gap_closed_max"] + 0.2


def test_a_correction_is_said_to_transfer_or_not():
    """``transfer``: a report shrink below zero, below half the select shrink, or below the weight
    refit's means the correction does not hold where nothing was chosen; each reason is named."""
    from hil.diagnose.pays import transfer

    assert transfer(0.9, 0.85, 0.3)["transfers"] is True
    assert transfer(0.9, 0.39, 0.1)["reasons"][0].startswith("shrinks the report RMS by 39%")
    worse = transfer(0.9, -1.97, 0.1)
    assert worse["transfers"] is False and "worse than the nominal" in worse["reasons"][0]
    below_w = transfer(0.6, 0.5, 0.55)
    assert below_w["transfers"] is False and "plain weight refit" in below_w["reasons"][0]


def test_a_creep_of_the_fit_recording_alone_does_not_transfer(tmp_path, capsys):
    """Fit on a rig with a creep, report on a recording of the nominal rig: the correction chosen
    makes the report data worse, and the result and the command say so; on a recording of the
    same rig it transfers."""
    fit = _rec({"creep": 1.0}, seed=1)
    same = diagnose(fit, MODEL, _rec({"creep": 1.0}, seed=1, traj=71))
    assert same.verdict == "creep" and same.transfers is True
    other = _rec({}, seed=1, traj=71)
    d = diagnose(fit, MODEL, other)
    assert d.verdict == "creep" and d.how_far["shrink"] < 0
    assert d.transfers is False and d.to_json()["transfers"] is False
    model = tmp_path / "m.toml"
    MODEL.save(model)
    a, b = _csv(tmp_path / "a.csv", fit), _csv(tmp_path / "b.csv", other)
    assert main(["diagnose", str(a), "--model", str(model), "--validate", str(b)]) == 0
    out = capsys.readouterr().out
    assert "transfers: NO" in out and "worse than the nominal model" in out


def _added(effect, seed: int, traj: int) -> Recording:
    """A truth-rig recording without effects, ``effect(t, y)`` [m] added to its position."""
    t, u, y = truth_record(MODEL, {}, duration=12.0, seed=seed, traj_seed=traj)
    return Recording({"t": t, "u": u, "y": y + effect(t, y)}, {}, "truth rig")


def test_a_warm_up_far_above_the_floor_is_a_drift_of_the_degree_the_data_choose():
    """An exponential warm-up of 300 nm (time constant 4 s: far from a ramp over 12 s) follows
    neither the input nor its rate; on the old code its ramp did not pay in every select block and
    the verdict was ``none``. The drift is a polynomial in time whose degree the select rows choose."""

    def warm(t, y):
        return 300e-9 * (1 - np.exp(-t / 4.0))

    d = diagnose(_added(warm, 0, 0), MODEL, _added(warm, 0, 500))
    assert d.verdict == "drift", d.effects
    (c,) = [c for c in d.contributions if c["effect"] == "drift"]
    assert len(c["params"]["shape"]) >= 1  # curved: more than a ramp
    assert d.how_far["shrink"] > 0.9 and d.transfers is True


def test_a_residual_far_above_the_floor_is_never_none(monkeypatch):
    """``none`` is said only of a residual near the noise floor: with every candidate but the
    weights' refit left out, a slow cycle of 15 nm over a 1 nm floor is ``unexplained``."""
    from hil.diagnose import diagnosis

    def cycle(t, y):
        return 15e-9 * np.sin(2 * np.pi * t / 9.0 + 0.7)

    d = diagnose(_added(cycle, 1, 1), MODEL, _added(cycle, 1, 501), candidates=("weights",))
    assert d.verdict == "unexplained", d.effects
    assert d.how_far["rms_before"] > diagnosis.NOISE_SIZE * d.how_far["noise_floor"]


def test_an_interpolation_error_with_a_third_harmonic_takes_it():
    """A sin/cos distortion gives a third harmonic of the encoder's phase beside the first: the
    interpolation error's Fourier order is chosen by the data, and the other recording's gap closes
    (with two harmonics only it stayed open)."""
    period = MODEL.encoder.signal_period

    def distorted(t, y):
        th = 2 * np.pi * y / period
        return 4e-9 * np.sin(th + 0.3) + 6e-9 * np.sin(3 * th + 1.1)

    d = diagnose(_added(distorted, 0, 0), MODEL, _added(distorted, 0, 500))
    assert d.verdict == "encoder_error", d.effects
    (c,) = [c for c in d.contributions if c["effect"] == "encoder_error"]
    assert c["params"]["amplitudes"] and c["params"]["amplitudes"][0] == pytest.approx(6e-9, rel=0.2)
    assert d.how_far["rms_after"] < 1.2 * d.how_far["noise_floor"] < d.how_far["rms_before"] / 3


def _log_creep_rig(of_position: bool, seed: int) -> Recording:
    """A rig whose creep follows the position (``of_position``: a log law on the PI output's
    steps, the displacement's own step response creeping) or the voltage (the same law on the
    voltage's steps), written here apart from ``hil.effects``: rests at random levels joined by
    0.1 s ramps, 12 s at 1 kHz, 1 nm of sensor noise, the model's encoder resolution."""
    rng = np.random.default_rng(seed)
    dt, n = 1e-3, 12000
    t = np.arange(n) * dt
    knots_t, knots_u, at = [0.0], [0.0], 0.3
    while at < t[-1]:
        knots_t += [at, at + 0.1]
        knots_u += [knots_u[-1], float(rng.uniform(0.0, 0.9 * MODEL.amplifier.v_max))]
        at += 0.1 + float(rng.uniform(0.3, 1.0))
    u = np.interp(t, knots_t, knots_u)
    r, w = np.asarray(MODEL.thresholds, float), np.asarray(MODEL.weights, float)
    h = _pi(u, r, w)
    drive = h if of_position else u * float(np.sum(w))  # the same size in metres
    kernel = np.log10(1.0 + t[1:] / 0.01)  # a step's creep 1, 2, ... samples after it
    steps = np.diff(drive, prepend=drive[0])
    creep = np.concatenate([[0.0], np.convolve(steps, kernel)[: n - 1]])
    y = h + 0.01 * creep + rng.normal(0.0, 1e-9, n)
    q = MODEL.encoder.resolution
    return Recording({"t": t, "u": u, "y": np.round(y / q) * q}, {}, "log-creep rig")


@pytest.mark.parametrize("of_position", [True, False])
def test_what_the_creep_follows_is_chosen_by_the_data(of_position):
    """A creep of the position (Jung and Gweon's measured step response) and one of the voltage
    (Kuhnen's creep operators) are each found as ``creep``, with what it follows chosen on the
    select rows. On the position's rig the voltage's form (all there was before) left 4.3 floors
    of the other recording above the noise; the position's leaves 2.2."""
    fit, val = _log_creep_rig(of_position, 1), _log_creep_rig(of_position, 2)
    d = diagnose(fit, MODEL, val, candidates=("weights", "creep"))
    assert d.verdict == "creep", (d.verdict, d.effects)
    (c,) = [s for s in d.steps if s["effect"] == "creep" and s.get("chosen")]
    assert c["params"]["by_position"] == (1.0 if of_position else 0.0)
    assert d.how_far["shrink"] > 0.9
    assert d.how_far["remaining_over_floor"] < 3.0

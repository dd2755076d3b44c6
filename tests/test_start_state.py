"""A recording that starts where an earlier run left the play operators (not demagnetised since):
the admissible states, their estimate, and the diagnosis of such recordings on the truth rig."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_sim.truth_rig import truth_record
from hil.cli import main
from hil.diagnose import diagnose
from hil.diagnose.state import admissible, choose, estimate_states
from hil.effects.rate_dependence import rate_plays
from hil.hysteresis import PrandtlIshlinskii
from hil.identify import identify
from hil.model import DEFAULT_MODEL, load_model
from hil.recording import Recording

MODEL = load_model()
R = np.asarray(MODEL.thresholds, float)
W = np.asarray(MODEL.weights, float)
V_MIN, V_MAX = MODEL.amplifier.v_min, MODEL.amplifier.v_max


def _plays_after(path, r):
    """Play outputs after the input ``path`` from rest at 0 V, written here apart from
    ``hil.hysteresis``: ``z_i = max(v - r_i, min(v + r_i, z_i))`` on a finely sampled path."""
    z = np.zeros(r.size)
    for a, b in zip([0.0, *path[:-1]], path, strict=True):
        for v in np.linspace(a, b, 50):
            z = np.maximum(v - r, np.minimum(v + r, z))
    return z


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(V_MIN, V_MAX), min_size=1, max_size=8))
def test_every_state_a_history_leaves_is_admissible(path):
    """The bounds the estimate searches in hold for any history in the amplifier's range."""
    z = _plays_after(path, R)
    lo, hi = admissible(path[-1], R, V_MIN, V_MAX)
    assert np.all(z >= lo - 1e-9) and np.all(z <= hi + 1e-9)
    d = np.abs(R[:, None] - R[None, :])
    assert np.all(np.abs(z[:, None] - z[None, :]) <= d + 1e-9)  # 1-Lipschitz in the threshold


def _input(seed=0, n=6000):
    rng = np.random.default_rng(seed)
    turns = np.concatenate([[0.0], rng.uniform(0.0, 0.9 * V_MAX, 12), [0.0]])
    return np.interp(np.linspace(0, turns.size - 1, n), np.arange(turns.size), turns)


@pytest.mark.parametrize(
    ("path", "order"),
    [
        ([210.0, 70.0, 160.0, 0.0], 1),  # unipolar moves, stopped at 0 V: one dominant extreme
        ([210.0, 70.0, 160.0, -120.0, 0.0], 2),  # bipolar: a maximum, then a minimum
        ([-200.0, 90.0, 0.0], 2),  # a minimum, then a maximum
    ],
)
def test_the_state_an_earlier_run_left_is_recovered(path, order):
    """A PI of known weights from the state a history left (computed here by its own play
    recursion), with sensor noise: the order chosen is the history's number of dominant extremes,
    and its prediction matches to a thousandth of the stroke."""
    u = _input()
    pi = PrandtlIshlinskii(R, W)
    rng = np.random.default_rng(3)
    y = pi.plays(u, _plays_after(path, R)) @ W + 1e-9 * rng.standard_normal(u.size)
    fit, judge = np.arange(0, u.size, 2), np.arange(1, u.size, 2)

    def resid(z):
        return (y - pi.plays(u, z) @ W)[judge]

    def cost(z):
        e = (y - pi.plays(u, z) @ W)[fit]
        return float(e @ e)

    states = estimate_states(cost, 0.0, R, V_MIN, V_MAX)
    k, r = choose(states, resid, 1e-9, 0.05)
    assert np.max(np.abs(resid(states[0]))) > 100e-9  # the virgin state is far off
    assert k == order, states
    assert np.max(np.abs(r)) < 1e-3 * np.ptp(y), (states[k], _plays_after(path, R))


def test_a_rate_law_starts_from_the_state_too():
    u = _input(1)
    t = np.arange(u.size) * 1e-3
    z = _plays_after([200.0, 0.0], R)
    np.testing.assert_allclose(
        rate_plays(t, u, R, 0.0, 100.0, state=z), PrandtlIshlinskii(R, W).plays(u, z), atol=1e-12
    )


def test_a_rate_law_on_a_denser_grid_starts_from_the_state_on_that_grid():
    """The diagnosis tries a rate law beside ``thresholds`` (the PI on a denser grid) on a
    recording that starts in a remanent state: the rate law's plays run on the dense grid, from
    the state interpolated onto it. (The model-length state was handed to the compiled kernel,
    which wrote past its end: a corrupted heap that killed a benchmark's worker.)"""
    from hil.diagnose.fit import Chain
    from hil.effects.rate_dependence import RateDependence

    u = _input(1)
    t = np.arange(u.size) * 1e-3
    z = _plays_after([200.0, 0.0], R)
    chain = Chain(MODEL, t, u, state=z)
    dense = chain.dense_grid(16)
    assert dense.size > R.size
    w = np.full(dense.size, float(W.mean()))
    still = RateDependence(widen_max=0.0, rate_scale=100.0)  # widens nothing: no change
    np.testing.assert_allclose(
        chain.run(w, [still], thresholds=dense), chain.run(w, [], thresholds=dense), atol=1e-15
    )
    fast = RateDependence(widen_max=5.0, rate_scale=100.0)
    y = chain.run(w, [fast], thresholds=dense)
    zd = np.interp(dense, R, z)
    expect = (
        chain.run(w, [], thresholds=dense)
        + (
            rate_plays(t, chain.v, dense, 5.0, 100.0, state=zd)
            - PrandtlIshlinskii(dense, w).plays(chain.v, zd)
        )
        @ w
    )
    np.testing.assert_allclose(y, expect, atol=1e-15)


def test_a_start_state_of_another_length_is_refused_not_written_past():
    u = _input(1)
    t = np.arange(u.size) * 1e-3
    short = np.zeros(R.size - 1)
    with pytest.raises(ValueError, match="start state of"):
        rate_plays(t, u, R, 1.0, 100.0, state=short)
    with pytest.raises(ValueError, match="start state of"):
        PrandtlIshlinskii(R, W).plays(u, short)
    with pytest.raises(ValueError, match="state of"):
        PrandtlIshlinskii(R, W).simulate(u, state=short)


def _rec(effects, seed, traj, before, duration=8.0):
    t, u, y = truth_record(MODEL, effects, duration=duration, seed=seed, traj_seed=traj, before=before)
    return Recording({"t": t, "u": u, "y": y}, {}, "truth rig")


def _csv(path, rec):
    rows = zip(rec.t.tolist(), rec.u.tolist(), rec.y.tolist(), strict=True)
    path.write_text("t,u,y\n" + "\n".join(f"{a!r},{b!r},{c!r}" for a, b, c in rows))
    return path


def test_recordings_of_a_rig_not_demagnetised_are_diagnosed_and_the_cli_says_so(tmp_path, capsys):
    """Both recordings start where an earlier 6 s run (another excitation, then a rest at 0 V) left
    the truth rig's plays: 200 nm off the virgin state, where the creep is a few tens. Before, the
    verdict was a weight refit on every such case (shrink 0.3)."""
    eff = {"creep": 0.6}
    fit = _csv(tmp_path / "fit.csv", _rec(eff, 0, 0, 6.0))
    val = _csv(tmp_path / "val.csv", _rec(eff, 0, 500, 6.0))
    args = ["diagnose", str(fit), "--model", str(DEFAULT_MODEL), "--validate", str(val)]
    args += ["--model-out", str(tmp_path / "m.toml"), "--report", str(tmp_path / "rep")]
    assert main([*args, "--json", str(tmp_path / "d.json")]) == 0
    out = capsys.readouterr().out
    assert "verdict: creep" in out
    assert "note: the recording and the validation recording start where an earlier run left" in out
    assert "hil run --demag" in out  # the default amplifier is bipolar
    doc = json.loads((tmp_path / "d.json").read_text())
    assert doc["how_far"]["shrink"] > 0.5
    s, v = doc["start_state"]["recording"], doc["start_state"]["validation"]
    assert not s["virgin"] and not v["virgin"] and s["beyond_the_first_round"]
    assert s["select_rms"] < 0.5 * s["select_rms_virgin"] and s["extremes_of_the_earlier_run"] == 1
    summary = (tmp_path / "rep" / "summary.md").read_text()
    assert "The validation recording starts where an earlier run left the actuator" in summary


def test_virgin_recordings_keep_the_virgin_state():
    d = diagnose(_rec({"drift": 0.6}, 1, 1, 0.0), MODEL, _rec({"drift": 0.6}, 1, 501, 0.0))
    assert d.start_state["recording"]["virgin"] and d.start_state["validation"]["virgin"]
    assert d.start_state["recording"]["state_V"] == [0.0] * R.size


def test_identify_fits_the_weights_from_the_state_an_earlier_run_left():
    """``hil identify`` on a recording of the truth rig after an earlier run: the weights fitted
    from the virgin state take up the remanence; from the estimated state they are the rig's, and
    the held-out part is predicted ten times better."""
    _, u, y = truth_record(MODEL, {}, duration=8.0, seed=0, before=6.0)
    ident = identify(u, y, thresholds=R, v_range=(V_MIN, V_MAX))
    old = identify(u, y, thresholds=R, start_state=False)
    assert ident.start_state is not None and ident.start_state_extremes == 1
    # the plays this input moves from that state (the last two, never spanned twice, stay put:
    # their weights are not identified here)
    np.testing.assert_allclose(ident.weights[:2], W[:2], rtol=0.02)
    assert np.max(np.abs(np.asarray(old.weights[:2]) - W[:2]) / W[:2]) > 0.1
    assert ident.heldout_rms < 0.1 * old.heldout_rms
    _, u, y = truth_record(MODEL, {}, duration=8.0, seed=0)
    virgin = identify(u, y, thresholds=R, v_range=(V_MIN, V_MAX))
    assert virgin.start_state is None and virgin.start_state_extremes == 0


def test_the_notes_on_a_start_state():
    """What ``hil diagnose`` prints: a state estimated; a state that explains most of the nominal
    misfit but was not adopted (a node in another process after an earlier run, with a 300 Hz
    low-pass: 418 -> 25 nm, the weights refit beside the bandwidth took the remanence up); and
    nothing for a small state a virgin recording's creep start made pay (29 -> 25 nm)."""
    from hil.cli.diagnose import start_state_notes

    virgin = {
        "virgin": True,
        "select_rms_virgin": 29e-9,
        "select_rms": 25e-9,
        "beyond_the_first_round": False,
    }
    assert start_state_notes({"recording": virgin, "validation": {"virgin": True}}, True) == []
    both = {"recording": {"virgin": False}, "validation": {"virgin": False}}
    (note,) = start_state_notes(both, False)
    assert note.startswith("note: the recording and the validation recording start where")
    assert "unipolar amplifier cannot demagnetise" in note
    hidden = dict(virgin, select_rms_virgin=418e-9)
    (note,) = start_state_notes({"recording": hidden}, True)
    assert "may start where an earlier run left" in note and "4.18e-07 m to 2.5e-08 m" in note
    assert "hil run --demag N" in note


def test_a_staircase_after_an_earlier_run_beside_a_resonance_keeps_the_weights():
    """A node that persists between runs (``hil sim`` in another process): a triangle, then a
    staircase that starts where the triangle left the plays, on a rig with a 250 Hz mode. From the
    virgin state a weight refit beside the resonance took up the remanence on the staircase and
    missed the triangle by 315 nm (1.4 nm before): the state was judged against the resonance and a
    refit together, with only a refit beside it. A state that explains most of the nominal's misfit
    is judged with the resonance beside it too: it is taken and the weights are left alone."""
    from dataclasses import replace

    from hil.physics.actuator import Actuator

    rig = replace(MODEL, effects={"dynamics": {"f_n": 250.0, "zeta": 0.15, "tau": 0.0}})
    dt, n = 1e-3, 8000
    t = np.arange(2 * n) * dt
    tri = np.interp(np.arange(n), [0, 2000, 4000, 6000, 8000], [0.0, 220.0, 0.0, 220.0, 0.0])  # [V]
    levels = [-30.0, 0.0, 75.0, 145.0, 218.0, 218.0, 218.0, 218.0, 218.0, 218.0]
    stair = np.repeat(levels, n // len(levels)).astype(float)  # as the loop drove it: steps, a hold
    u = np.concatenate([tri, stair])
    y = Actuator(rig).simulate(t, u)
    rng = np.random.default_rng(5)
    y = y + 2e-10 * rng.standard_normal(y.size)
    res = MODEL.encoder.resolution
    y = np.round(y / res) * res

    def rec(a, b):
        return Recording({"t": t[a:b] - t[a], "u": u[a:b], "y": y[a:b]}, {}, "rig")

    d = diagnose(rec(n, 2 * n), MODEL, rec(0, n))
    assert not d.start_state["recording"]["virgin"] and d.start_state["validation"]["virgin"]
    assert d.start_state["recording"]["judged_beside"] == ["dynamics"]
    assert d.effects == ["dynamics"], d.effects
    assert d.how_far["rms_after"] < 0.5 * d.how_far["rms_before"], d.how_far

"""Fast tests of the truth generator itself (not of any diagnosis tool)."""

import hashlib
import json
import os
import sys
import tomllib

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "scripts"))
from physics_truth import pi, trajectories  # noqa: E402
from physics_truth.__main__ import main  # noqa: E402
from physics_truth.cases import build, case_id, spec_list  # noqa: E402
from physics_truth.chain import position  # noqa: E402


def test_play_closed_form_equals_eq7_recursion():
    rng = np.random.default_rng(0)
    u = np.cumsum(rng.standard_normal(5000))
    r = np.array([0.0, 0.5, 2.0, 7.0])
    a = pi.play_const(u, r)
    b = pi.play_loop(u, np.tile(r, (u.size, 1)))
    ref = np.zeros(r.size)
    c = np.empty_like(a)
    for k, x in enumerate(u):  # eq. (7) literally
        ref = np.maximum(x - r, np.minimum(x + r, ref))
        c[k] = ref
    assert np.array_equal(a, c) and np.array_equal(b, c)


def test_pi_monotone_on_monotone_input_and_loading_curve():
    thr = np.arange(6) * 25.0
    w = 3e-8 * 0.8 ** np.arange(6)
    u = np.linspace(0, 150, 3001)
    y = pi.pi_output(u, thr, w)
    assert np.all(np.diff(y) >= 0)
    assert y[-1] == pytest.approx(pi.loading_stroke(thr, w, 150.0))
    yd = pi.pi_output(u[::-1], thr, w)  # decreasing input -> non-increasing output
    assert np.all(np.diff(yd) <= 1e-18)


def test_pi_loop_is_closed_and_hysteretic():
    thr = np.arange(5) * 30.0
    w = 2e-8 * 0.7 ** np.arange(5)
    u = np.concatenate([np.linspace(0, 150, 500), np.linspace(150, 0, 500), np.linspace(0, 150, 500)])
    y = pi.pi_output(u, thr, w)
    assert y[1499] == pytest.approx(y[499])
    assert y[750] > y[250]  # falling branch above rising branch at 75 V


@pytest.mark.parametrize("kind", trajectories.KINDS)
def test_trajectories_start_at_rest_and_stay_in_range(kind):
    t, u, _ = trajectories.make(kind, 14.0, 1000.0, 150.0, np.random.default_rng(3))
    assert u[0] == 0.0 and u.min() >= 0.0 and u.max() <= 150.0
    assert u.max() > 50.0


def _spec(kind, name=None):
    for s in spec_list(short=True):
        if s[0] == kind and (name is None or (s[1] and s[1][0][0] == name)):
            return s
    raise KeyError(kind)


def test_null_case_is_nominal_plus_noise_only():
    spec = ("null", [], None, "white")
    rig, eff, op, recs, check = build(7, spec)
    for rec in recs.values():
        y_nom = pi.pi_output(rec["u"], rig["thresholds"], rig["weights"])
        res = rec["y"] - y_nom
        q = rig["signal_period"] / rig["interpolation"]
        assert abs(np.mean(res)) < 5 * rig["noise_sigma_m"] / np.sqrt(res.size) + q
        assert np.std(res) == pytest.approx(np.sqrt(rig["noise_sigma_m"] ** 2 + q * q / 12), rel=0.1)
        assert abs(np.corrcoef(res, rec["u"])[0, 1]) < 0.05


def test_effect_contributions_exceed_noise_and_vanish_without_effect():
    spec = _spec("single", "creep")
    rig, eff, op, recs, check = build(11, spec)
    assert check["passed"] and check["fit"]["creep_over_noise"] >= 3
    rec = recs["fit"]
    y0 = position(rig, {}, None, rec["t"], rec["u"], rec["drift_seed"])
    assert np.allclose(y0, pi.pi_output(rec["u"], rig["thresholds"], rig["weights"]), atol=1e-15)


def _read_case(d):
    out = {}
    for which in ("fit", "report"):
        with open(os.path.join(d, f"{which}.csv")) as f:
            assert f.readline().strip() == "t,u,y"
        a = np.loadtxt(os.path.join(d, f"{which}.csv"), delimiter=",", skiprows=1)
        out[which] = a
    with open(os.path.join(d, "model.toml"), "rb") as f:
        out["model"] = tomllib.load(f)
    with open(os.path.join(d, "truth.json")) as f:
        out["truth"] = json.load(f)
    return out


def test_files_parse_and_keep_the_contract(tmp_path):
    assert (
        main(["--out", str(tmp_path), "--first-seed", "40", "--short", "--cases", "null,outside", "--quiet"])
        == 0
    )
    dirs = sorted(os.listdir(tmp_path))
    assert len(dirs) == 2
    for d in dirs:
        c = _read_case(tmp_path / d)
        tr = c["truth"]
        assert tr["case_id"] == d and tr["kind"] in ("null", "outside")
        for k in (
            "case_id",
            "kind",
            "effects",
            "accept",
            "forms",
            "params",
            "noise_rms_m",
            "fs_hz",
            "fit_trajectory",
            "report_trajectory",
            "seed",
        ):
            assert k in tr
        assert tr["effects"] == [] and tr["fit_trajectory"] != tr["report_trajectory"]
        m = c["model"]
        thr, w = np.array(m["hysteresis"]["thresholds"]), np.array(m["hysteresis"]["weights"])
        assert thr[0] == 0.0 and np.all(np.diff(thr) > 0) and w[0] > 0 and np.all(np.cumsum(w) > 0)
        assert m["amplifier"]["v_min"] == 0.0 and m["amplifier"]["v_max"] in (150.0, 250.0)
        for which in ("fit", "report"):
            a = c[which]
            t, u = a[:, 0], a[:, 1]
            dt = np.diff(t)
            assert t[0] == 0.0 and u[0] == 0.0
            assert np.allclose(dt, 1.0 / tr["fs_hz"], atol=2e-6)
            assert 12.0 <= t[-1] + dt[0] <= 20.0 + 1e-9
            assert u.min() >= 0 and u.max() <= m["amplifier"]["v_max"]


def test_deterministic(tmp_path):
    def digest(p):
        h = hashlib.sha256()
        for root, _, files in sorted(os.walk(p)):
            for f in sorted(files):
                h.update(f.encode())
                h.update(open(os.path.join(root, f), "rb").read())
        return h.hexdigest()

    for sub in ("a", "b"):
        main(["--out", str(tmp_path / sub), "--first-seed", "5", "--short", "--cases", "null", "--quiet"])
    assert digest(tmp_path / "a") == digest(tmp_path / "b")


def test_case_list_sizes_and_ids():
    full, short = spec_list(False), spec_list(True)
    assert 60 <= len(full) <= 90 and 10 <= len(short) <= 14
    kinds = {s[0] for s in full}
    assert kinds == {"single", "pair", "null", "outside"}
    assert len([s for s in full if s[0] == "pair"]) >= 8
    ids = [case_id(100 + i, s) for i, s in enumerate(full)]
    assert len(set(ids)) == len(ids) and ids[0].startswith("s100_single_")
    # every effect has at least two forms among the singles
    forms = {}
    for s in full:
        if s[0] == "single":
            forms.setdefault(s[1][0][0], set()).add(s[1][0][1])
    assert len(forms) == 10 and all(len(v) >= 2 for v in forms.values())


def test_linear_forms_have_unit_dc_gain_and_delays_shift():
    from physics_truth import amplifier, delay, drift, dynamics, encoder

    rng = np.random.default_rng(2)
    rig = {"fs_hz": 2000.0, "v_max": 150.0, "signal_period": 1e-6}
    dt = 1.0 / 20000
    x = np.ones(40000)
    x[0] = 0.0
    for f in amplifier.FORMS:
        p = amplifier.draw(f, 2, rng, rig)
        assert amplifier.apply_bandwidth(p, x, dt)[-1] == pytest.approx(1.0, rel=1e-6)
    for f in dynamics.FORMS:
        p = dynamics.draw(f, 3, rng, rig)
        assert dynamics.apply(p, x, dt)[-1] == pytest.approx(1.0, rel=1e-4)
    s = np.sin(np.arange(500) / 30.0)
    assert np.allclose(delay.shift(s, 20)[20:], s[:-20])
    t = np.arange(1000) / 1000.0
    for f in drift.FORMS:
        p = drift.draw(f, 2, rng, rig)
        d = drift.realise(p, t, np.random.default_rng(1))
        assert d[0] == 0.0 and 5e-9 < np.max(np.abs(d)) < 1e-6
    p = encoder.draw("offset_gain", 2, rng, rig)
    xs = np.linspace(0, 5e-6, 2001)
    e = encoder.measure(p, xs, 1e-6) - xs
    assert e[0] == 0.0 and np.allclose(e[:1000], e[400:1400], atol=1e-12)  # periodic, period 1 µm

"""Model files: the default loads, bad ones are refused with errors that name the problem."""

import numpy as np
import pytest

from hil.effects import EFFECTS, build_effects
from hil.model import ModelFileError, load_model

GOOD = """
[hysteresis]
thresholds = [0.0, 62.5, 125.0, 187.5]
weights = [3.0e-8, 1.2e-8, 0.8e-8, 0.5e-8]
[amplifier]
v_min = -250.0
v_max = 250.0
[encoder]
signal_period = 0.5e-6
interpolation = 4096
"""


def test_default_model_is_the_design_contract():
    m = load_model()
    assert m.thresholds == [0.0, 62.5, 125.0, 187.5]
    assert m.amplifier.v_min == -250.0 and m.amplifier.v_max == 250.0
    assert m.encoder.resolution == pytest.approx(0.5e-6 / 4096)
    assert m.effects == {}


def test_round_trip_through_toml(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text(GOOD + "[effects.creep]\ngains = [1e-9]\ntaus = [0.3]\n")
    m = load_model(p)
    q = m.save(tmp_path / "again.toml")
    m2 = load_model(q)
    assert m2.thresholds == m.thresholds and m2.weights == m.weights
    assert m2.effects == {"creep": {"gains": [1e-9], "taus": [0.3], "by_position": 0.0}}


def test_the_amplifiers_low_pass_round_trips(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text(GOOD.replace("v_max = 250.0", "v_max = 250.0\nbandwidth = 60.0\ndamping = 0.8"))
    m2 = load_model(load_model(p).save(tmp_path / "again.toml"))
    assert (m2.amplifier.bandwidth, m2.amplifier.damping) == (60.0, 0.8)
    assert load_model().amplifier.damping == 0.0  # one pole unless given


@pytest.mark.parametrize(
    "text, msg",
    [
        ("", r"missing required section \[hysteresis\]"),
        ("[hysteresis", "not valid TOML"),
        (
            GOOD.replace("thresholds = [0.0, 62.5, 125.0, 187.5]", "thresholds = [0.0, 62.5, 50.0, 187.5]"),
            "strictly increasing",
        ),
        (
            GOOD.replace("weights = [3.0e-8, 1.2e-8, 0.8e-8, 0.5e-8]", "weights = [3.0e-8]"),
            "lengths must match",
        ),
        (GOOD.replace("weights = [3.0e-8, 1.2e-8, 0.8e-8, 0.5e-8]", 'weights = "heavy"'), "list of numbers"),
        (GOOD.replace("v_max = 250.0", "v_max = -300.0"), "v_min < v_max"),
        (GOOD.replace("v_max = 250.0\n", ""), "needs 'v_max'"),
        (GOOD.replace("v_max = 250.0", "v_max = 250.0\ndamping = -5.0"), "damping >= 0"),
        (GOOD.replace("v_max = 250.0", "v_max = 250.0\ndamping = 0.7"), "damping = 0.7 needs a bandwidth"),
        (GOOD.replace("interpolation = 4096", "interpolation = 0"), "interpolation"),
        (GOOD.replace("[encoder]", "[encoder]\nresolutoin = 3"), "unknown key"),
        (GOOD + "[effects.gremlins]\nx = 1\n", "unknown effect"),
        (GOOD + "[effects.creep]\ngains = [1e-9]\ntaus = [-1.0]\n", "taus must be positive"),
        (GOOD + "[effects.dynamics]\nf_n = 'fast'\nzeta = 0.1\n", "finite number"),
        (GOOD + "[effects.dynamics]\nf_n = 60.0\nzeta = 0.1\ntau = -1e-4\n", "tau must be >= 0"),
        # hostile tests 8 and 9: a default taken silently, values no rig has
        (GOOD + "[effects.delay]\n", r"\[effects.delay\] needs T"),
        (GOOD + "[effects.creep]\ngains = [1e-9]\n", r"\[effects.creep\] needs taus"),
        (GOOD + "[effects.dynamics]\nf_n = 300.0\n", r"\[effects.dynamics\] needs zeta"),
        (GOOD + "[effects.encoder_error]\nperiod = 5e-7\n", r"\[effects.encoder_error\] needs amplitude"),
        (GOOD + "[effects.encoder_error]\namplitude = 1e-3\nperiod = 5e-7\n", "no longer rises"),
        (GOOD + "[effects.asymmetry]\nlevels = [1e-6]\ngains = [1e6]\n", "beyond the 1 m"),
        (GOOD + "[effects.drift]\nrate = 0.0\noffset = 2.0\n", "beyond the 1 m"),
        (GOOD + "[controller]\nkind = 'bangbang'\n", "kind"),
        # what the loop rate cannot run: silently dropped, or absurd
        (GOOD + "[effects.dynamics]\nf_n = 600.0\nzeta = 0.1\n", "at or above the Nyquist frequency"),
        (GOOD + "[controller]\nrate = 2000.0\n[effects.dynamics]\nf_n = 1000.0\nzeta = 0.1\n", "1000 Hz"),
        (GOOD + "[effects.delay]\nT = 10.0\n", "beyond 0.1 s"),
        (GOOD + "[effects.creep]\ngains = [1e-9, -2e-9]\ntaus = [0.1, 1.0]\n", "gains must be >= 0"),
    ],
)
def test_bad_model_files_are_refused(tmp_path, text, msg):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ModelFileError, match=msg) as info:
        load_model(p)
    assert "bad.toml" in str(info.value)


def test_missing_model_file_is_named(tmp_path):
    with pytest.raises(ModelFileError, match="nothere.toml"):
        load_model(tmp_path / "nothere.toml")


@pytest.mark.parametrize(
    "name, params",
    [(n, {}) for n in sorted(EFFECTS)]
    + [("rate_dependence", {"rate_tau": 3e-3}), ("dynamics", {"tau": 8e-5})]
    + [
        ("drift", {"shape": [2e-9, -1e-9], "span": 0.05}),
        ("encoder_error", {"amplitudes": [1e-9], "phases": [0.4]}),
    ],
)
def test_effect_streaming_equals_batch(name, params):
    """Each effect's streaming form (the simulator's tick) equals its array form (the diagnosis)."""
    m = load_model()
    eff = build_effects({name: params})[0].bind(m.thresholds, m.weights)
    dt = 1e-3
    t = np.arange(2000) * dt
    u = 100 * np.sin(2 * np.pi * 2 * t) + 20 * (t > 0.5)
    y = 3e-8 * u
    batch = eff.apply(t, u, y)
    st = eff.stepper(dt)
    stream = np.array([st.step(uk, yk, tk) for uk, yk, tk in zip(u, y, t, strict=True)])
    np.testing.assert_allclose(stream, batch, rtol=1e-9, atol=1e-15)
    assert np.max(np.abs(batch - y)) > 1e-11, f"{name} with default parameters does nothing"


@pytest.mark.parametrize(
    "f_n, zeta, tau",
    [(3.0, 0.01, 0.0), (120.0, 0.05, 0.0), (400.0, 0.6, 0.0), (120.0, 0.05, 8e-5), (60.0, 0.3, 1e-3)],
)
def test_the_resonance_is_scipys_bilinear_transform(f_n, zeta, tau):
    """``Dynamics.coeffs`` writes the bilinear transform prewarped at ``f_n`` out; it must be
    scipy's (``bilinear`` at the prewarped rate), with the fast pole ``1 / (1 + tau s)`` too; and
    the sampled mode has the continuous one's response at ``f_n`` (unwarped, a 150 Hz mode at
    1 kHz was read as 162 Hz)."""
    from scipy.signal import bilinear, freqs, freqz

    from hil.effects.dynamics import Dynamics

    dt = 1e-3
    wn = 2 * np.pi * f_n
    den = np.polymul([1.0, 2 * zeta * wn, wn * wn], [tau, 1.0]) if tau else [1.0, 2 * zeta * wn, wn * wn]
    fs_warped = 0.5 * wn / np.tan(0.5 * wn * dt)  # s = 2 fs (z - 1) / (z + 1), prewarped at wn
    bd, ad = bilinear([wn * wn], den, fs=fs_warped)
    b, a = Dynamics(f_n=f_n, zeta=zeta, tau=tau).coeffs(dt)
    np.testing.assert_allclose(b, np.ravel(bd), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(a, ad, rtol=1e-9, atol=1e-15)
    _, h_d = freqz(b, a, worN=[wn * dt])
    _, h_c = freqs([wn * wn], den, worN=[wn])
    if not tau:  # the prewarp is exact at wn for the mode alone
        np.testing.assert_allclose(h_d, h_c, rtol=1e-9)
    _, h_unwarped = freqz(*bilinear([wn * wn], den, fs=1 / dt), worN=[wn * dt])
    assert abs(h_d[0] - h_c[0]) <= abs(h_unwarped[0] - h_c[0]) + 1e-12


def test_free_notes_of_any_toml_kind_are_kept_and_written_back(tmp_path, capsys):
    # hostile test 7: a sub-table in [meta] (or [identification]) made every command fail with
    # "internal error: TypeError" once the model was written into a recording's sidecar
    from hil.cli import main

    base = load_model().to_toml()
    p = tmp_path / "m.toml"
    p.write_text(
        base + '\n[meta]\nwhen = 2026-12-25T04:00:00Z\nday = 2026-12-25\nnote = "a\\nb \\"q\\""\n'
        "sub = {a = 1, b = [1, 2]}\n[meta.deep]\nx = 1\n[identification.fit]\nrms = 1e-9\n"
    )
    m = load_model(p)
    m.save(tmp_path / "back.toml")
    assert load_model(tmp_path / "back.toml").notes == m.notes
    assert m.notes["meta"]["deep"] == {"x": 1} and m.notes["meta"]["note"] == 'a\nb "q"'
    rec, log = tmp_path / "r.csv", tmp_path / "r.blf"
    assert main(["run", "--model", str(p), "--duration", "0.2", "--record", str(rec), "--log", str(log)]) == 0
    assert rec.exists() and log.stat().st_size > 0


def test_every_parameter_an_effect_runs_with_is_in_the_model_and_its_sidecar(tmp_path):
    # hostile test 8: parameters left out took defaults that nothing recorded
    p = tmp_path / "m.toml"
    p.write_text(GOOD + "[effects.dynamics]\nf_n = 300.0\nzeta = 0.2\n")
    m = load_model(p)
    assert m.effects["dynamics"] == {"f_n": 300.0, "zeta": 0.2, "tau": 0.0}
    assert "tau = 0.0" in m.to_toml().split("[effects.dynamics]")[1]


def test_a_resonance_diagnosed_above_the_models_nyquist_takes_the_recordings_rate(tmp_path):
    """A mode fitted on a 2 kHz recording at 700 Hz, for a model whose loop rate is 1 kHz: the
    augmented model says the rate it was seen at (a 1 kHz loop cannot run it; the model file
    refuses it there), and loads."""
    from hil.diagnose.fit import Fit
    from hil.diagnose.result import augmented
    from hil.effects.dynamics import Dynamics

    p = tmp_path / "m.toml"
    p.write_text(GOOD)
    m = load_model(p)
    fit = Fit(frozenset({"dynamics"}), np.asarray(m.weights), [Dynamics(f_n=700.0, zeta=0.05)], 0.0, {}, 2)
    aug = augmented(m, fit, sample_rate=2000.0)
    assert aug.controller.rate == 2000.0
    assert aug.notes["meta"]["diagnosis_controller_rate_was_hz"] == 1000.0
    assert load_model(aug.save(tmp_path / "aug.toml")).effects["dynamics"]["f_n"] == 700.0
    # below the model's Nyquist frequency the model's rate stays
    low = Fit(frozenset({"dynamics"}), np.asarray(m.weights), [Dynamics(f_n=300.0, zeta=0.05)], 0.0, {}, 2)
    assert augmented(m, low, sample_rate=2000.0).controller.rate == 1000.0

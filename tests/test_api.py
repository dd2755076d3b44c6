"""The public Python API: reprs that paste back, final states, empty inputs, exports, typed seams."""

import math

import numpy as np
import pytest

import hil
from hil.control import Feedback, HysteresisFeedforward
from hil.hysteresis import HybridMEM, InverseFeedforward, PrandtlIshlinskii

R, W = [0.0, 62.5, 125.0, 187.5], [3.0e-8, 1.2e-8, 0.8e-8, 0.5e-8]


@pytest.mark.parametrize(
    "obj",
    [
        pytest.param(PrandtlIshlinskii(R, W), id="pi"),
        pytest.param(HybridMEM(R, W), id="mem"),
        pytest.param(InverseFeedforward(R, W), id="inverse-default"),
        pytest.param(
            InverseFeedforward(R, W, method="euler", u_min=-250.0, u_max=250.0, on_saturation="raise"),
            id="inverse-all-options",
        ),
        pytest.param(Feedback.lowpass(10.0, 5e9, 1e-3), id="feedback-lowpass"),
        pytest.param(HysteresisFeedforward(R, W), id="loop-feedforward-unbounded"),
        pytest.param(HysteresisFeedforward(R, W, -250.0, 250.0, "euler"), id="loop-feedforward"),
        pytest.param(Feedback.pi(1e6, 3e7, 5e-4, "zoh"), id="feedback-pi"),
    ],
)
def test_repr_pastes_back(obj):
    classes = (PrandtlIshlinskii, HybridMEM, InverseFeedforward, Feedback, HysteresisFeedforward)
    ns = {c.__name__: c for c in classes}
    again = eval(repr(obj), ns)  # noqa: S307 - the point of the test
    assert type(again) is type(obj) and repr(again) == repr(obj)
    for name in ("thresholds", "weights"):
        if hasattr(obj, name):
            np.testing.assert_array_equal(getattr(again, name), getattr(obj, name))
    for name in ("method", "u_min", "u_max", "on_saturation", "b0", "b1", "a1", "dt"):
        if hasattr(obj, name):
            assert getattr(again, name) == getattr(obj, name)


def test_simulate_hands_back_its_final_state():
    pi = PrandtlIshlinskii(R, W)
    u = 200 * np.sin(np.linspace(0, 7, 500))
    whole = pi.simulate(u)
    y1, x1 = pi.simulate(u[:200], return_state=True)
    y2, x2 = pi.simulate(u[200:], state=x1, return_state=True)
    np.testing.assert_array_equal(np.concatenate([y1, y2]), whole)
    np.testing.assert_array_equal(x2, pi.plays(u)[-1])
    assert pi.simulate([], return_state=True)[1] is None


def test_plays_of_nothing_is_an_empty_table():
    x = PrandtlIshlinskii(R, W).plays([])
    assert x.shape == (0, 4)


@pytest.mark.parametrize("method", ["exact", "euler"])
@pytest.mark.parametrize("how", ["run", "step"])
def test_raise_on_saturation_leaves_the_state_alone(method, how):
    inv = InverseFeedforward(R, W, method=method, u_min=-100.0, u_max=100.0, on_saturation="raise")
    inv.run(np.linspace(0, 1e-6, 20))
    before = (inv.u, inv.momentum.copy(), inv.output(), inv.saturated)
    with pytest.raises(ValueError, match="outside"):
        inv.run([2e-6, 1e-4]) if how == "run" else inv.step(1e-4)
    assert (inv.u, inv.output(), inv.saturated) == (before[0], before[2], before[3])
    np.testing.assert_array_equal(inv.momentum, before[1])
    clip = InverseFeedforward(R, W, method=method, u_min=-100.0, u_max=100.0)
    clip.run(np.linspace(0, 1e-6, 20))
    assert clip.step(1e-4) == 100.0 and clip.saturated == 1


def test_feedforward_bounds_are_u_min_u_max_everywhere():
    ff = HysteresisFeedforward(R, W, u_min=-50.0, u_max=60.0)
    assert (ff.inverse.u_min, ff.inverse.u_max) == (-50.0, 60.0)
    with pytest.warns(DeprecationWarning, match="u_min"):
        old = HysteresisFeedforward(R, W, v_min=-50.0, v_max=60.0)
    assert (old.inverse.u_min, old.inverse.u_max) == (-50.0, 60.0)
    assert math.isinf(HysteresisFeedforward(R, W).inverse.u_max)


def test_package_exports_the_main_names():
    for name in hil.__all__:
        assert getattr(hil, name) is not None, name
    assert hil.PrandtlIshlinskii is PrandtlIshlinskii
    with pytest.raises(AttributeError):
        hil.no_such_name  # noqa: B018


def test_searches_find_the_zero_of_a_linear_error():
    from hil.searches import manual_search, secant_search

    tried = []

    def error(v):  # the asymptotic error is linear in the tuned value (eq. (4))
        tried.append(v)
        return 0.3 * (1.0 - v / 7.3)

    v = manual_search(error, 0.0, 0.5, -math.inf, 200, refine=2)
    assert abs(v - 7.3) <= 0.5 / 100 + 1e-12 and len(tried) < 60
    tried.clear()
    assert secant_search(error, 0.0, 0.5, 1e-9, -100, 100) == pytest.approx(7.3, abs=1e-6)
    assert len(tried) <= 4


def test_runner_demag_is_a_field_with_a_bus_default(tmp_path):
    from hil.bus import BusConfig
    from hil.model import load_model
    from hil.trajectories import step
    from hil.tuning import Runner, spring_defaults

    model = load_model()
    sim = Runner(model, tmp_path / "a", bus=BusConfig("virtual", "x"), progress=False)
    rig = Runner(model, tmp_path / "b", bus=BusConfig("socketcan", "can0"), progress=False)
    assert (sim.demag_cycles, rig.demag_cycles) == (0, 10)
    told = Runner(model, tmp_path / "c", bus=BusConfig("virtual", "x"), progress=False, demag_cycles=4)
    traj = step(1e-6, 0.2)
    assert sim.with_demag(traj, 0.1) is traj
    longer = told.with_demag(traj, 0.1)
    assert longer.duration == pytest.approx(traj.duration + 4 * 0.1, abs=2e-3)
    k = sum(model.weights)
    assert spring_defaults(model) == pytest.approx((0.02 / k, 0.3 * k * model.amplifier.v_max))


def test_import_hil_is_cheap():
    import subprocess
    import sys

    code = "import sys, hil; print(any(m in sys.modules for m in ('numba', 'can', 'scipy', 'matplotlib')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"

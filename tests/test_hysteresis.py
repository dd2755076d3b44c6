"""The hysteresis core: play operator, PI model, hybrid-MEM element and the inverse."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.hysteresis import HybridMEM, InverseFeedforward, PrandtlIshlinskii, play
from hil.plots import EXAMPLE2_THRESHOLDS, EXAMPLE2_TURNS, EXAMPLE2_WEIGHTS, example2_input


@st.composite
def pi_models(draw, max_n=6):
    n = draw(st.integers(1, max_n))
    gaps = draw(st.lists(st.floats(0.05, 3.0), min_size=n - 1, max_size=n - 1))
    r = np.concatenate([[0.0], np.cumsum(gaps)]) if n > 1 else np.array([0.0])
    w = np.array(draw(st.lists(st.floats(0.05, 5.0), min_size=n, max_size=n)))
    return r, w


@st.composite
def piecewise_monotone(draw, n_turns=8, max_samples=40):
    turns = draw(st.lists(st.floats(-10, 10), min_size=2, max_size=n_turns))
    parts = []
    for a, b in zip(turns[:-1], turns[1:], strict=True):
        m = draw(st.integers(1, max_samples))
        parts.append(np.linspace(a, b, m + 1)[:-1])
    parts.append([turns[-1]])
    return np.concatenate(parts)


def play_reference(u, r, y0=None):
    """Eq. (7) sample by sample, written out plainly."""
    y = max(u[0] - r, min(u[0] + r, 0.0)) if y0 is None else y0
    out = []
    for uk in u:
        y = max(uk - r, min(uk + r, y))
        out.append(y)
    return np.array(out)


@given(piecewise_monotone(), st.floats(0, 5))
def test_play_matches_eq7(u, r):
    np.testing.assert_array_equal(play(u, r), play_reference(u, r))


def test_play_initial_condition_and_y0():
    assert play([3.0], 1.0)[0] == 2.0  # max(3 - 1, min(3 + 1, 0))
    assert play([-3.0], 1.0)[0] == -2.0
    assert play([0.5], 1.0)[0] == 0.0
    assert play([0.5], 1.0, y0=1.2)[0] == 1.2
    with pytest.raises(ValueError, match="threshold"):
        play([0.0], -1.0)


@given(pi_models(), piecewise_monotone())
def test_pi_is_weighted_sum_of_plays(model, u):
    r, w = model
    y = PrandtlIshlinskii(r, w).simulate(u)
    ref = sum(wj * play_reference(u, rj) for rj, wj in zip(r, w, strict=True))
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-12 * (1 + np.max(np.abs(ref))))


@given(pi_models(), piecewise_monotone())
def test_hybrid_mem_equals_pi(model, u):
    r, w = model
    y = PrandtlIshlinskii(r, w).simulate(u)
    m = HybridMEM(r, w).simulate(u)
    stroke = max(np.ptp(y), 1.0)
    assert np.max(np.abs(m - y)) <= 1e-12 * stroke


def test_hybrid_mem_mapping_and_reset():
    mem = HybridMEM([0.0, 1.0, 2.0], [1.0, 2.0, 3.0])
    assert mem.M(np.array([0.0, 0.5, 0.5])) == 1.0  # only r=0 active
    assert mem.M(np.array([0.0, 1.0, 1.5])) == 3.0  # |p_2| >= r_2
    assert mem.M(np.array([0.0, -1.0, -2.0])) == 6.0
    np.testing.assert_array_equal(mem.reset_map(np.array([5.0, -5.0, 1.0])), [0.0, -1.0, 1.0])


@given(pi_models(), piecewise_monotone())
def test_streaming_step_equals_simulate(model, u):
    r, w = model
    pi = PrandtlIshlinskii(r, w)
    stepped = np.array([pi.step(x) for x in u])
    np.testing.assert_array_equal(stepped, PrandtlIshlinskii(r, w).simulate(u))
    # the state is readable and settable: continuing from it equals one long run
    pi2 = PrandtlIshlinskii(r, w)
    pi2.state = pi.state
    tail = np.array([1.0, -2.0, 0.5])
    np.testing.assert_array_equal([pi2.step(x) for x in tail], [pi.step(x) for x in tail])


@given(pi_models(), piecewise_monotone(), st.integers(2, 5))
def test_rate_independence(model, u, factor):
    """Slowing the input down (each sample repeated) leaves the output path unchanged."""
    r, w = model
    pi = PrandtlIshlinskii(r, w)
    slow = np.repeat(u, factor)
    np.testing.assert_array_equal(pi.simulate(slow)[::factor], pi.simulate(u))
    # and a finer sampling of the same piecewise-linear input gives the same values at the knots
    t = np.arange(u.size)
    tf = np.linspace(0, u.size - 1, (u.size - 1) * factor + 1)
    fine = pi.simulate(np.interp(tf, t, u))
    np.testing.assert_allclose(fine[::factor], pi.simulate(u), atol=1e-9 * (1 + np.ptp(u)))


@given(pi_models(), st.lists(st.floats(-30, 30), min_size=1, max_size=80))
def test_exact_inverse_is_identity(model, y_d):
    """Any sampled y_d, also with steps that cross several thresholds or reverse direction."""
    r, w = model
    y_d = np.array(y_d)
    u = InverseFeedforward(r, w).run(y_d)
    y = PrandtlIshlinskii(r, w).simulate(u, state=np.zeros(r.size))
    assert np.max(np.abs(y - y_d)) <= 1e-11 * (1 + np.max(np.abs(y_d)))


def test_exact_inverse_streaming_equals_run():
    r, w = [0.0, 1.0, 2.0], [1.0, 0.5, 0.25]
    y_d = np.sin(np.linspace(0, 12, 300)) * 4
    a = InverseFeedforward(r, w).run(y_d)
    inv = InverseFeedforward(r, w)
    b = np.array([inv.step(v) for v in y_d])
    np.testing.assert_array_equal(a, b)


def test_inverse_initial_state_settable():
    r, w = np.array([0.0, 1.0]), np.array([1.0, 1.0])
    inv = InverseFeedforward(r, w)
    inv.set_state(2.0, p0=[0.0, 1.0])  # at u = 2, the r=1 play at its upper edge: x = [2, 1]
    assert inv.output() == pytest.approx(3.0)
    u = inv.run(np.array([3.0, 3.5]))
    y = PrandtlIshlinskii(r, w).simulate(u, state=[2.0, 1.0])
    np.testing.assert_allclose(y, [3.0, 3.5], atol=1e-12)
    np.testing.assert_allclose(inv.momentum, [0.0, 1.0])


def test_euler_error_shrinks_with_step():
    """Forward Euler (eq. (21)-(24)): error proportional to the sample time."""
    r, w = [0.0, 1.0, 2.0, 3.0], [1.0, 1.5, 2.0, 2.5]
    pi = PrandtlIshlinskii(r, w)
    errs = []
    steps = [2000, 4000, 8000, 16000]
    for n in steps:
        t = np.linspace(0, 4 * np.pi, n)
        y_d = 10 * np.sin(t) * (1 - t / (8 * np.pi))
        u = InverseFeedforward(r, w, method="euler").run(y_d)
        errs.append(np.max(np.abs(pi.simulate(u, state=np.zeros(4)) - y_d)))
    slope = np.polyfit(np.log(steps), np.log(errs), 1)[0]
    assert -1.3 < slope < -0.7, (errs, slope)
    exact = InverseFeedforward(r, w).run(y_d)
    assert np.max(np.abs(pi.simulate(exact, state=np.zeros(4)) - y_d)) < 1e-10


def test_inverse_refuses_bad_models():
    with pytest.raises(ValueError, match="Assumption 5"):
        InverseFeedforward([0.5, 1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="first weight"):
        InverseFeedforward([0.0, 1.0], [0.0, 1.0])
    with pytest.raises(ValueError, match="branch slope"):
        InverseFeedforward([0.0, 1.0], [1.0, -2.0])
    with pytest.raises(ValueError, match="method"):
        InverseFeedforward([0.0], [1.0], method="rk4")


def test_inverse_saturation_clips_and_counts():
    inv = InverseFeedforward([0.0], [1.0], u_min=-1.0, u_max=1.0)
    u = inv.run(np.array([0.5, 2.0, 3.0, 0.0]))
    np.testing.assert_array_equal(u, [0.5, 1.0, 1.0, 0.0])
    assert inv.saturated == 2
    strict = InverseFeedforward([0.0], [1.0], u_min=-1.0, u_max=1.0, on_saturation="raise")
    with pytest.raises(ValueError, match="outside"):
        strict.run(np.array([2.0]))


@pytest.mark.parametrize(
    "r, w, msg",
    [
        ([0.0, -1.0], [1.0, 1.0], "non-negative"),
        ([-1.0, 0.0], [1.0, 1.0], "non-negative"),
        ([0.0, 1.0, 1.0], [1.0, 1.0, 1.0], "strictly increasing"),
        ([0.0, 2.0, 1.0], [1.0, 1.0, 1.0], "strictly increasing"),
        ([0.0, 1.0], [1.0, np.nan], "weights must be finite"),
        ([0.0, 1.0], [1.0], "lengths must match"),
        ([], [], "at least one"),
    ],
)
def test_pi_refuses_bad_parameters(r, w, msg):
    with pytest.raises(ValueError, match=msg):
        PrandtlIshlinskii(r, w)


def test_nan_input_refused():
    pi = PrandtlIshlinskii([0.0], [1.0])
    with pytest.raises(ValueError, match="NaN"):
        pi.simulate([0.0, np.nan])
    with pytest.raises(ValueError, match="non-finite"):
        InverseFeedforward([0.0], [1.0]).step(float("nan"))


def test_example2_turning_points():
    """Example 2 (Fig. 4-6) values at the turning points, worked by hand from eq. (7)."""
    t, u = example2_input(50)
    y = PrandtlIshlinskii(EXAMPLE2_THRESHOLDS, EXAMPLE2_WEIGHTS).simulate(u)
    at_turns = y[np.searchsorted(t, np.arange(len(EXAMPLE2_TURNS)))]
    # u: 0 -> 5 -> -4 -> 3 -> -2 -> 1 -> 0, plays (r = 0, 1, 2, 3), y = sum w_j x_j:
    # t1: x = (5, 4, 3, 2) -> 5 + 6 + 6 + 5 = 22
    # t2: x = (-4, -3, -2, -1) -> -4 - 4.5 - 4 - 2.5 = -15
    # t3: x = (3, 2, 1, 0) -> 3 + 3 + 2 + 0 = 8
    # t4: x = (-2, -1, 0, 0) -> -2 - 1.5 + 0 + 0 = -3.5
    # t5: x = (1, 0, 0, 0) -> 1
    # t6: x = (0, 0, 0, 0) -> 0
    np.testing.assert_allclose(at_turns, [0.0, 22.0, -15.0, 8.0, -3.5, 1.0, 0.0], atol=1e-12)

"""The play operators' state at a recording's start: the virgin state, or what an earlier run left.

The model, its identification and the diagnosis's candidates start every play operator in the
paper's virgin state (``virgin_state``). A rig that ran before and was not demagnetised since starts
where that run left it: the remanent state. The plays whose thresholds the recording's input never
spans twice keep that state's mark to the end, so every candidate misfits the whole recording
(200 nm on the truth rig after a previous run, where the effects are a few nm) and the diagnosis
names the wrong effect. The state is then a nuisance to estimate, as the sensor's offset is.

The admissible states of plays of thresholds ``r`` [V] at the first input ``v0``: each output
within ``[v0 - r, v0 + r]`` (a play's band), reachable from the virgin state by inputs in the
amplifier's range, and 1-Lipschitz in ``r`` (``|z_i - z_j| <= |r_i - r_j|``: a play's output after
any history is the memory curve of the input's past dominant extremes, of slopes +-1). The
estimate is not free in those bounds: the plays of thresholds the input never spans twice are
seen only where it nears their band's edge, and a free state there takes up what an effect leaves
(a delay's misfit moved the verdict to a bandwidth). It is the state of a history of one or two
dominant extremes (``estimate_states``), fitted by the caller's cost; each order beyond the
virgin state is kept only when it pays on samples it was not fitted on (``choose``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.optimize import minimize, minimize_scalar

from hil.diagnose.pays import real_and_matters
from hil.hysteresis import PrandtlIshlinskii, virgin_state

EXTREMES = 17  # an earlier run's extreme on a grid of this many points each side of v0
PAIR_GRID = 9  # a maximum and a minimum on a grid of this many points each


def admissible(v0: float, r: np.ndarray, v_min: float, v_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Bounds [V] of each play's state at first input ``v0``: within its band around ``v0`` and
    reachable from the virgin state by inputs in ``[v_min, v_max]``."""
    lo = np.maximum(v0 - r, np.minimum(0.0, v_min + r))
    hi = np.minimum(v0 + r, np.maximum(0.0, v_max - r))
    return lo, np.maximum(hi, lo)


def memory_horizon(v: np.ndarray, r: np.ndarray) -> int:
    """The first sample [index] by which the input ``v`` [V] has spanned twice every threshold of
    ``r`` that it ever spans twice: from there on those plays no longer depend on their start state
    (the others, never wiped, depend on it to the end)."""
    lo, hi = np.minimum.accumulate(v), np.maximum.accumulate(v)
    span = hi - lo
    wiped = 2 * np.asarray(r, float)
    wiped = wiped[wiped <= span[-1]] if v.size else wiped[:0]
    if not wiped.size:
        return 0
    return int(np.searchsorted(span, float(wiped.max()), side="left"))


def after_path(v0: float, extremes: list[float], r: np.ndarray) -> np.ndarray:
    """The play state [V] an earlier run leaves that went from rest at 0 V through ``extremes``
    [V] and then to ``v0``."""
    path = np.array([0.0, *extremes, v0])
    return PrandtlIshlinskii(r, np.ones(r.size)).plays(path, virgin_state(0.0, r))[-1]


def _line(f: Callable[[float], float], a: float, b: float, tol: float) -> tuple[float, float]:
    """The least of ``f`` on ``[a, b]``: a grid (``f`` is not unimodal), then refined about its best."""
    grid = np.linspace(a, b, EXTREMES)
    costs = [f(x) for x in grid]
    k = int(np.argmin(costs))
    step = (b - a) / (EXTREMES - 1)
    res = minimize_scalar(
        f, bounds=(max(a, grid[k] - step), min(b, grid[k] + step)), method="bounded", options={"xatol": tol}
    )
    return (float(res.x), float(res.fun)) if res.fun < costs[k] else (float(grid[k]), float(costs[k]))


def estimate_states(
    cost: Callable[[np.ndarray], float], v0: float, r: np.ndarray, v_min: float, v_max: float
) -> list[np.ndarray]:
    """The play states of least ``cost`` of each order: the virgin state; the state an earlier run
    leaves that went from rest at 0 V through one extreme to ``v0`` (a run that ended at its lowest
    input, as one ``hil run`` stopped at 0 V after unipolar moves, leaves that); and, when the
    range extends both sides of ``v0``, through a maximum and a minimum in either order. The caller
    keeps a higher order only when it pays (``choose``)."""
    r = np.asarray(r, float)
    tol = 1e-4 * (v_max - v_min)
    lo, hi = admissible(v0, r, v_min, v_max)

    def state(extremes: list[float]) -> np.ndarray:
        return np.clip(after_path(v0, extremes, r), lo, hi)

    def of(extremes: list[float]) -> float:
        return cost(state(extremes))

    out = [np.clip(virgin_state(v0, r), lo, hi)]
    sides = [(a, b) for a, b in ((v0, v_max), (v_min, v0)) if b > a]
    ones = {side: _line(lambda x: of([x]), *side, tol) for side in sides}  # (extreme, cost)
    if not ones:
        return out
    e1, _ = min(ones.values(), key=lambda x: x[1])
    out.append(state([e1]))
    if len(sides) == 2:  # a maximum and a minimum, in either order: a grid, then Nelder-Mead
        (a_up, b_up), (a_dn, b_dn) = sides
        twos = []
        for max_first in (True, False):

            def two(x: np.ndarray, max_first: bool = max_first) -> float:
                hi_e, lo_e = float(np.clip(x[0], a_up, b_up)), float(np.clip(x[1], a_dn, b_dn))
                return of([hi_e, lo_e] if max_first else [lo_e, hi_e])

            grid = [
                np.array([h, lo])
                for h in np.linspace(a_up, b_up, PAIR_GRID)
                for lo in np.linspace(a_dn, b_dn, PAIR_GRID)
            ]
            x0 = min(grid, key=two)
            step = np.array([(b_up - a_up), (b_dn - a_dn)]) / (PAIR_GRID - 1)
            res = minimize(
                two,
                x0,
                method="Nelder-Mead",
                options={
                    "initial_simplex": [x0, x0 + [step[0], 0], x0 + [0, step[1]]],
                    "xatol": tol,
                    "fatol": 0.0,
                    "maxfev": 80,
                },
            )
            hi_e, lo_e = float(np.clip(res.x[0], a_up, b_up)), float(np.clip(res.x[1], a_dn, b_dn))
            twos.append((float(res.fun), [hi_e, lo_e] if max_first else [lo_e, hi_e]))
        out.append(state(min(twos)[1]))
    return out


def choose(
    states: list[np.ndarray], resid: Callable[[np.ndarray], np.ndarray], floor: float, min_shrink: float
) -> tuple[int, np.ndarray]:
    """The order (index into ``states``) and residual of the highest-order state whose residual on
    the judging samples (``resid``) pays beyond the lower one kept (``real_and_matters``)."""
    k, r_k = 0, resid(states[0])
    for j in range(1, len(states)):
        r_j = resid(states[j])
        if real_and_matters(r_k, r_j, floor, min_shrink):
            k, r_k = j, r_j
    return k, r_k

"""The generic one-parameter searches the tuning procedures use, independent of CAN and tuning.

``evaluate(value) -> signed error`` runs one experiment; the searches decide which values to try.
``manual_search`` is the paper's fixed steps (with an engineer's finer refinement after),
``secant_search`` the secant on an error that is linear in the value (eq. (4), Remark 7).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

__all__ = ["manual_search", "secant_search"]


def manual_search(
    evaluate: Callable[[float], float],
    start: float,
    step: float,
    lower: float,
    limit: int,
    refine: int = 2,
) -> float:
    """Fixed steps from ``start`` by ``step`` until ``|error|`` grows again; the best value wins.

    ``lower``: values at or below it are never tried (weights stay positive); ``limit``: the most
    experiments. With ``refine`` > 0 the engineer's usual next move follows: from the best value,
    step ten times finer towards the sign change of the error, again until it grows; ``refine``
    times.
    """
    seen: list[tuple[float, float]] = []  # (value, signed error)
    v, n = start, 0
    for level in range(refine + 1):
        prev = math.inf
        grew = False
        while n < limit:
            err = evaluate(v)
            n += 1
            seen.append((v, err))
            if abs(err) > prev:
                grew = True
                break
            prev = abs(err)
            v_next = v + step
            if v_next <= lower:
                break
            v = v_next
        best_v, best_e = min(seen, key=lambda p: abs(p[1]))
        if not grew and level == 0:
            bound = f" or before the limit {lower:.4g}" if math.isfinite(lower) else ""
            warnings.warn(
                f"the error did not grow again within {limit} experiments{bound}: the best value "
                "seen is kept; start further away or take larger steps",
                stacklevel=3,
            )
        if level == refine or n >= limit or best_e == 0.0 or len(seen) < 2:
            return best_v
        (v0, e0), (v1, e1) = seen[-2], seen[-1]
        slope = (e1 - e0) / (v1 - v0) if v1 != v0 else 0.0
        if slope == 0.0:
            return best_v
        direction = -math.copysign(1.0, best_e) * math.copysign(1.0, slope)
        step = direction * abs(step) / 10.0
        v = best_v + step
    return min(seen, key=lambda p: abs(p[1]))[0]


def secant_search(
    evaluate: Callable[[float], float],
    v0: float,
    v1: float,
    tol: float,
    lo: float,
    hi: float,
    limit: int = 8,
) -> float:
    """Secant search for the zero of the (linear) asymptotic error, from ``v0`` and ``v1``, kept
    within ``[lo, hi]``; stops when ``|error| <= tol``. Returns the best value tried."""
    e0 = evaluate(v0)
    e1 = evaluate(v1)
    seen = [(abs(e0), v0), (abs(e1), v1)]
    for _ in range(limit):
        if abs(e1) <= tol or e1 == e0:
            break
        v2 = v1 - e1 * (v1 - v0) / (e1 - e0)
        v2 = min(max(v2, lo), hi)
        if abs(v2 - v1) <= 1e-4 * abs(v1):
            break
        v0, e0, v1 = v1, e1, v2
        e1 = evaluate(v1)
        seen.append((abs(e1), v1))
    return min(seen)[1]

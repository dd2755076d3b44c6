"""numba's ``njit`` with its on-disk cache where one can be written.

numba refuses ``cache=True`` at import ("no locator available") when neither the source's folder
nor a user cache folder is writable: a read-only install run by a user without a home, say.
There the kernels compile at first use instead, and nothing else changes."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from numba import njit as _njit


def njit(**options: Any) -> Callable[[Callable[..., Any]], Any]:
    """``numba.njit(**options)``, dropping ``cache=True`` where numba cannot cache."""

    def decorate(fn: Callable[..., Any]) -> Any:
        if options.get("cache"):
            try:
                return _njit(**options)(fn)
            except RuntimeError:  # numba: "cannot cache function ...: no locator available"
                pass
        return _njit(**{**options, "cache": False})(fn)

    return decorate

"""A stable inverse of a sampled linear part ``B(z^-1) / A(z^-1)`` (and a delay) with a preview.

Each zero ``beta`` of ``B`` is inverted according to where it lies:

- well inside the unit circle: a causal, stable pole of the inverse;
- well outside: stable inversion, the anti-causal series ``-sum_k beta^-k z^k`` (a preview of the
  reference, truncated where its terms fall below ``1e-9``);
- a real zero near ``-1`` (the bilinear transform's, a half-sample delay's): the zero phase error
  tracking controller (Tomizuka 1987), ``(1 - beta z) / |1 - beta|^2`` divided by the zero-phase
  ``|1 - beta z^-1|^2 / |1 - beta|^2`` written as ``1 - x``, whose inverse is the truncated series
  ``1 + x + ... + x^K``: exact to ``x^(K+1)`` at low frequencies (``x`` is ``sin^2`` of half the
  sample phase for ``beta = -1``), bounded at Nyquist where the model is not trusted;
- anywhere else near the unit circle (or at ``+1``, no gain at DC): not stably invertible, refused.

The inverse is a Laurent polynomial (an FIR filter reading ``preview`` samples ahead) followed by
a causal all-pole filter. Polynomials here are in ``z^-1``: ``(c, p0)`` means ``sum_i c_i z^-(p0 + i)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.errors import BadInput

__all__ = ["NotInvertible", "LinearInverse", "stable_inverse", "delay_factor"]

INSIDE = 0.95  # |beta| below this: a causal pole of the inverse
OUTSIDE = 1.05  # |beta| above this: stable inversion by preview
SERIES_TOL = 1e-9  # the anti-causal series is cut where its terms fall below this
MAX_PREVIEW = 200  # samples: a longer preview is refused (the zero is too close to the circle)


class NotInvertible(BadInput):
    """An effect of a model whose inverse would be unstable (or does not exist): refused."""


Laurent = tuple[np.ndarray, int]


def _mul(p: Laurent, q: Laurent) -> Laurent:
    return np.convolve(p[0], q[0]), p[1] + q[1]


@dataclass
class LinearInverse:
    """``num`` (an FIR over ``num.size`` samples, the first ``preview`` of them ahead) followed by
    ``1 / den`` (``den[0] = 1``, causal). ``parts`` names the factors that were inverted."""

    num: np.ndarray
    den: np.ndarray
    preview: int
    parts: list[str]

    @classmethod
    def identity(cls) -> LinearInverse:
        """The inverse of nothing: ``u = y``."""
        return cls(np.array([1.0]), np.array([1.0]), 0, [])

    def then(self, other: LinearInverse) -> LinearInverse:
        """The product of two inverses (they commute: both are linear and time invariant)."""
        num = np.convolve(self.num, other.num)
        den = np.convolve(self.den, other.den)
        return LinearInverse(num, den, self.preview + other.preview, self.parts + other.parts)

    def gain(self, n: int = 512) -> float:
        """The largest gain of the inverse over frequency (how much it amplifies noise)."""
        w = np.linspace(0.0, np.pi, n)
        zi = np.exp(-1j * w)
        h = np.polyval(self.num[::-1], zi) / np.polyval(self.den[::-1], zi)
        return float(np.max(np.abs(h)))

    def apply(self, x: np.ndarray) -> np.ndarray:
        """The inverse on a whole record, at rest at its first value before it and held at its last
        beyond it (the preview's end): for tests and batch use."""
        from scipy.signal import lfilter, lfilter_zi

        x = np.asarray(x, float)
        if x.size == 0:
            return x.copy()
        p = self.preview
        xp = np.concatenate([x, np.full(p, x[-1])])
        n = max(self.num.size, self.den.size)
        num = np.concatenate([self.num, np.zeros(n - self.num.size)])
        den = np.concatenate([self.den, np.zeros(n - self.den.size)])
        if n == 1:
            return num[0] * x
        y = lfilter(num, den, xp, zi=lfilter_zi(num, den) * x[0])[0]
        out: np.ndarray = y[p:]
        return out


def delay_factor(T: float, dt: float) -> tuple[int, np.ndarray]:
    """The delay effect's sampled form (``hil.effects.delay``): ``z^-n ((1 - f) + f z^-1)``."""
    n_f = T / dt
    n = int(np.floor(n_f))
    f = n_f - n
    return n, np.array([1.0 - f, f])


def stable_inverse(
    name: str, b: np.ndarray, a: np.ndarray, *, delay: int = 0, order: int = 4
) -> LinearInverse:
    """The stable inverse of ``z^-delay B / A`` (``b``, ``a`` in powers of ``z^-1``) with a preview.

    ``order`` is the truncation ``K`` of the series at zeros near ``-1``. Raises ``NotInvertible``
    naming ``name`` for a zero that cannot be inverted stably.
    """
    b = np.trim_zeros(np.asarray(b, float), "b")
    a = np.trim_zeros(np.asarray(a, float), "b")
    if b.size == 0 or a.size == 0 or a[0] == 0:
        raise NotInvertible(f"[effects.{name}]: the linear part has no gain: nothing to invert")
    lead = 0
    while b[0] == 0.0:  # leading zeros of B: more delay
        b, lead = b[1:], lead + 1
    num: Laurent = (np.asarray(a, float) / (b[0]), -(delay + lead))  # z^{n} A / b0
    den = np.array([1.0])
    inside: list[complex] = []
    for beta in np.roots(b) if b.size > 1 else []:
        m = abs(beta)
        if m < INSIDE:
            inside.append(beta)
        elif m > OUTSIDE:
            k = int(np.ceil(np.log(SERIES_TOL) / -np.log(m)))
            if k > MAX_PREVIEW:
                raise NotInvertible(f"[effects.{name}]: a zero at {beta:.4g} needs a preview of {k} samples")
            coef = -(beta ** -np.arange(k, 0, -1.0))  # z^k ... z^1
            num = _mul(num, (coef.astype(complex), -k))
        elif abs(beta.imag) < 1e-3 and beta.real < 0:  # a repeated root at -1 splits by ~1e-5
            br = float(beta.real)
            c2 = (1.0 - br) ** 2
            zpetc: Laurent = (np.array([-br, 1.0]) / c2, -1)  # (1 - beta z) / (1 - beta)^2
            x: Laurent = (np.array([br, -2.0 * br, br]) / c2, -1)
            series: Laurent = (np.array([1.0]), 0)
            xk: Laurent = (np.array([1.0]), 0)
            for _ in range(order):
                xk = _mul(xk, x)
                series = _add(series, xk)
            num = _mul(_mul(num, zpetc), series)
        else:
            raise NotInvertible(
                f"[effects.{name}]: a zero at {complex(beta):.4g} lies on the unit circle (|z| = {m:.3f}): "
                "its inverse would be unstable, and it is not one ZPETC can take (a real zero near -1)"
            )
    if inside:
        den = np.real(np.poly(inside))
    c, p0 = num
    c = np.real_if_close(c, tol=1e6)
    if np.iscomplexobj(c):
        c = c.real
    c = np.asarray(c, float)
    # never a preview of a negative number of samples: shift into the past with leading zeros
    if p0 > 0:
        c, p0 = np.concatenate([np.zeros(p0), c]), 0
    return LinearInverse(np.asarray(c, float), den, -p0, [name])


def _add(p: Laurent, q: Laurent) -> Laurent:
    lo = min(p[1], q[1])
    hi = max(p[1] + p[0].size, q[1] + q[0].size)
    out = np.zeros(hi - lo, dtype=np.result_type(p[0], q[0]))
    out[p[1] - lo : p[1] - lo + p[0].size] += p[0]
    out[q[1] - lo : q[1] - lo + q[0].size] += q[0]
    return out, lo

"""The real SH basis for any l_max, vectorized (Dr.Jit or numpy arrays alike).

References
----------
[1] R. Green. Spherical Harmonic Lighting: The Gritty Details. GDC 2003.  Eq. (6): definition of
    the real basis; the associated-Legendre recurrences P_m^m, P_{m+1}^m and the l-recurrence
    (listed in its section "Evaluating the SH functions"); K_l^m.
[2] P.-P. Sloan. Stupid Spherical Harmonics (SH) Tricks. GDC 2008.  Appendix: evaluating the
    azimuthal factor from (x, y) without trigonometry, (x + i y)^m = sin^m θ e^{imφ}.
[3] W. A. Heiskanen, H. Moritz. Physical Geodesy, 1967, §1-14: the fully normalized
    recurrences (Green's recurrences with K_l^m folded in), which never form (2m-1)!! or
    (l+m)! and so neither overflow nor underflow in float32 for l <= 32.

Conventions (basis, phase, order, axes) are those of :mod:`shbake.conventions`.

With ``Q_l^m(z) = K_l^m P_l^m(z) / (1 - z²)^{m/2}`` (a polynomial in z; m >= 0), Green's
recurrences [1] with K folded in [3] become::

    Q_0^0     = 1 / (2√π)
    Q_m^m     = -√((2m+1) / (2m)) · Q_{m-1}^{m-1}                      (P_m^m = (-1)^m (2m-1)!! s^m)
    Q_{m+1}^m = √(2m+3) · z · Q_m^m                                    (P_{m+1}^m = (2m+1) z P_m^m)
    Q_l^m     = a_lm (z Q_{l-1}^m - b_lm Q_{l-2}^m)                    (the l-recurrence)
    a_lm = √((4l²-1) / (l²-m²)),  b_lm = √(((l-1)²-m²) / (4(l-1)²-1))

and ``Y_l^{±m} = √2 Q_l^m(z) · {Re, Im}(x + i y)^m`` (m > 0), ``Y_l^0 = Q_l^0(z)`` [2].
"""

from __future__ import annotations

import functools
import math

import numpy as np

from .conventions import L_MAX_LIMIT, check_l_max, n_coeffs, sh_index
from .errors import UsageError

SQRT2 = math.sqrt(2.0)


def K(l: int, m: int) -> float:
    """Normalization K_l^m = √((2l+1)/(4π) · (l-|m|)!/(l+|m|)!) by a stable product [1].

    Parameters
    ----------
    l, m : int
        Band and order, |m| <= l.

    Returns
    -------
    float
        K_l^m (it depends on |m| only).

    Raises
    ------
    UsageError
        |m| > l or l < 0.
    """
    if l < 0 or abs(m) > l:
        raise UsageError(f"K(): need 0 <= |m| <= l, got l={l}, m={m}")
    m = abs(m)
    ratio = 1.0
    for k in range(l - m + 1, l + m + 1):  # (l-m)!/(l+m)! = Π 1/k, never forming a factorial
        ratio /= k
    return math.sqrt((2 * l + 1) / (4 * math.pi) * ratio)


@functools.lru_cache(maxsize=None)
def _recurrence(l_max: int):
    """Constants of the normalized recurrences: Q_m^m, √(2m+3), and (a_lm, b_lm)."""
    qmm = [1.0 / (2.0 * math.sqrt(math.pi))]
    for m in range(1, l_max + 1):
        qmm.append(-math.sqrt((2 * m + 1) / (2 * m)) * qmm[-1])
    ab = {}
    for m in range(l_max + 1):
        for l in range(m + 2, l_max + 1):
            a = math.sqrt((4 * l * l - 1) / (l * l - m * m))
            b = math.sqrt(((l - 1) ** 2 - m * m) / (4 * (l - 1) ** 2 - 1))
            ab[l, m] = (a, b)
    return qmm, ab


def legendre_q(z, l_max: int) -> dict:
    """``{(l, m): Q_l^m(z)}`` for 0 <= m <= l <= l_max (see the module docstring).

    ``z`` is a numpy or Dr.Jit array; the results have its type.  Multiply by ``sin^m θ`` for
    the normalized associated Legendre function ``K_l^m P_l^m(cos θ)``.
    """
    qmm, ab = _recurrence(l_max)
    q = {}
    zero = z * 0.0
    for m in range(l_max + 1):
        q[m, m] = zero + qmm[m]
        if m + 1 <= l_max:
            q[m + 1, m] = z * (math.sqrt(2 * m + 3) * qmm[m])
        for l in range(m + 2, l_max + 1):
            a, b = ab[l, m]
            q[l, m] = a * (z * q[l - 1, m] - b * q[l - 2, m])
    return q


def azimuthal(x, y, l_max: int):
    """``(C_m, S_m) = (Re, Im)(x + i y)^m`` for m = 0..l_max, by the angle-addition recurrence."""
    c, s = [x * 0.0 + 1.0], [x * 0.0]
    for m in range(1, l_max + 1):
        c.append(x * c[-1] - y * s[-1])
        s.append(x * s[-1] + y * c[-2])
    return c, s


def sh_eval(x, y, z, l_max: int) -> list:
    """All (l_max+1)² basis functions at unit vectors (x, y, z), in flat order k = l(l+1)+m.

    Parameters
    ----------
    x, y, z : numpy.ndarray or Dr.Jit array
        Components of unit vectors (any float dtype; Dr.Jit arrays stay Dr.Jit arrays).
    l_max : int
        Highest band.

    Returns
    -------
    list
        N = (l_max+1)² arrays of the type of ``z``, Y_k at every vector.

    Raises
    ------
    UsageError
        l_max out of [0, 32].
    """
    if not (isinstance(l_max, int) and 0 <= l_max <= L_MAX_LIMIT):  # cheap: called per search step
        check_l_max(l_max, "sh_eval()")
    q = legendre_q(z, l_max)
    c, s = azimuthal(x, y, l_max)
    out = [None] * n_coeffs(l_max)
    for l in range(l_max + 1):
        out[sh_index(l, 0)] = q[l, 0]
        for m in range(1, l + 1):
            qs = q[l, m] * SQRT2
            out[sh_index(l, m)] = qs * c[m]
            out[sh_index(l, -m)] = qs * s[m]
    return out


@functools.lru_cache(maxsize=None)
def sphere_rule(l_max: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes (Q, 3) and weights (Q,) of a rule exact for polynomials of degree 2·l_max on the
    sphere: Gauss–Legendre in z (l_max+1 nodes) × uniform φ (2·l_max+2 nodes).  So any product
    of two basis functions of bands <= l_max integrates exactly (to float64 rounding)."""
    zn, zw = np.polynomial.legendre.leggauss(l_max + 1)
    nphi = 2 * l_max + 2
    phi = (np.arange(nphi) + 0.5) * (2.0 * math.pi / nphi)
    z = np.repeat(zn, nphi)
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    d = np.stack([r * np.tile(np.cos(phi), l_max + 1), r * np.tile(np.sin(phi), l_max + 1), z], -1)
    return d, np.repeat(zw, nphi) * (2.0 * math.pi / nphi)


def sh_eval_np(dirs, l_max: int) -> np.ndarray:
    """The basis at unit directions in numpy float64.

    Parameters
    ----------
    dirs : array_like
        Unit vectors (..., 3).
    l_max : int
        Highest band.

    Returns
    -------
    numpy.ndarray
        (..., N) basis values, N = (l_max+1)², order k = l(l+1)+m.

    Raises
    ------
    UsageError
        l_max out of [0, 32].
    """
    d = np.asarray(dirs, dtype=np.float64)
    return np.stack(sh_eval(d[..., 0], d[..., 1], d[..., 2], l_max), axis=-1)

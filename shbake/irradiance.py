"""Irradiance from radiance coefficients: E_lm = Â_l L_lm, and the 9-term quadratic form.

References
----------
[1] R. Ramamoorthi, P. Hanrahan. An Efficient Representation for Irradiance Environment Maps.
    SIGGRAPH 2001.  Eq. (7): E_lm = Â_l L_lm; eq. (9): Â_l in closed form; eq. (12): the
    matrix form E(n) = nᵀ M n with constants c1..c5.
[2] R. Green. Spherical Harmonic Lighting: The Gritty Details. GDC 2003 (basis constants).

Ramamoorthi–Hanrahan's basis has no Condon–Shortley phase; shbake's has (conventions), so the
odd-m coefficients L_1,±1 and L_2,±1 enter eq. (12) with the opposite sign here.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from .conventions import band_of_index, sh_index
from .errors import UsageError


def a_hat(l: int) -> float:
    """Â_l, the clamped-cosine coefficient of RH 2001 [1, eq. 9].

    Â_0 = π, Â_1 = 2π/3, Â_l = 0 for odd l > 1, and for even l
    Â_l = 2π (-1)^{l/2-1} / ((l+2)(l-1)) · l! / (2^l ((l/2)!)²).

    Parameters
    ----------
    l : int
        The band, >= 0.

    Returns
    -------
    float
        Â_l.

    Raises
    ------
    UsageError
        l < 0.
    """
    if l < 0:
        raise UsageError(f"a_hat(): l must be >= 0, got {l}")
    if l == 0:
        return math.pi
    if l == 1:
        return 2.0 * math.pi / 3.0
    if l % 2:
        return 0.0
    central = 1.0  # l! / (2^l ((l/2)!)²) = Π_{k=1}^{l/2} (2k-1)/(2k), a stable product
    for k in range(1, l // 2 + 1):
        central *= (2 * k - 1) / (2 * k)
    return 2.0 * math.pi * (-1) ** (l // 2 - 1) / ((l + 2) * (l - 1)) * central


@functools.lru_cache(maxsize=None)
def a_hat_per_index(l_max: int) -> np.ndarray:
    """Â_l for every flat index k (length (l_max+1)²), read-only (cached: every bake asks)."""
    out = np.array([a_hat(l) for l in band_of_index(l_max)])
    out.setflags(write=False)
    return out


def irradiance_coeffs(radiance: np.ndarray) -> np.ndarray:
    """Irradiance coefficients E_lm = Â_l L_lm [1, eq. 7].

    Parameters
    ----------
    radiance : array_like
        Radiance coefficients (N, ...), N = (l_max+1)².

    Returns
    -------
    numpy.ndarray
        E_lm, float64, same shape.

    Raises
    ------
    None
        The band of each index follows from N.
    """
    radiance = np.asarray(radiance, dtype=np.float64)
    l_max = math.isqrt(radiance.shape[0]) - 1
    return radiance * a_hat_per_index(l_max).reshape((-1,) + (1,) * (radiance.ndim - 1))


# Constants of [1, eq. 12], derived from Â_l and the basis constants of [2]:
#   c1 = Â_2 · ½√(15/π) / 2 = Â_2 · ¼√(15/π)   (xy, yz, xz enter the symmetric M twice)
#   c2 = Â_1 · ½√(3/π) / 2
#   c3 = 3 Â_2 · ¼√(5/π),  c4 = Â_0 · ½√(1/π),  c5 = Â_2 · ¼√(5/π)
C1 = a_hat(2) * 0.25 * math.sqrt(15.0 / math.pi)
C2 = a_hat(1) * 0.25 * math.sqrt(3.0 / math.pi)
C3 = 3.0 * a_hat(2) * 0.25 * math.sqrt(5.0 / math.pi)
C4 = a_hat(0) * 0.5 * math.sqrt(1.0 / math.pi)
C5 = a_hat(2) * 0.25 * math.sqrt(5.0 / math.pi)


def quadratic_form(radiance: np.ndarray) -> np.ndarray:
    """M of [1, eq. 12], so that E(n) = (n, 1)ᵀ M (n, 1) per channel.

    The signs of the odd-m terms follow shbake's Condon–Shortley basis (module docstring).

    Parameters
    ----------
    radiance : array_like
        At least the first 9 radiance coefficients, (N >= 9, channels).

    Returns
    -------
    numpy.ndarray
        (4, 4, channels).

    Raises
    ------
    UsageError
        Fewer than 9 coefficients.
    """
    lc = np.asarray(radiance, dtype=np.float64)
    if lc.shape[0] < 9:
        raise UsageError(f"quadratic_form(): needs 9 coefficients (l_max >= 2), got {lc.shape[0]}")
    L = {lm: lc[sh_index(*lm)] for lm in [(0, 0), (1, -1), (1, 0), (1, 1), (2, -2), (2, -1),
                                          (2, 0), (2, 1), (2, 2)]}
    m11, m1m1, m21, m2m1 = -L[1, 1], -L[1, -1], -L[2, 1], -L[2, -1]  # undo Condon–Shortley
    return np.array([
        [C1 * L[2, 2], C1 * L[2, -2], C1 * m21, C2 * m11],
        [C1 * L[2, -2], -C1 * L[2, 2], C1 * m2m1, C2 * m1m1],
        [C1 * m21, C1 * m2m1, C3 * L[2, 0], C2 * L[1, 0]],
        [C2 * m11, C2 * m1m1, C2 * L[1, 0], C4 * L[0, 0] - C5 * L[2, 0]],
    ])


def eval_quadratic_form(m: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """E(n) = (n, 1)ᵀ M (n, 1) for normals (..., 3) → (..., channels)."""
    n = np.asarray(normals, dtype=np.float64)
    nh = np.concatenate([n, np.ones(n.shape[:-1] + (1,))], axis=-1)
    return np.einsum("...a,abc,...b->...c", nh, m, nh)

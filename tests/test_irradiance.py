"""Irradiance: Â_l against published values and brute-force integration, closed-form
environments, brute-force cosine integration of a map, and the RH quadratic form."""

import math

import numpy as np
import pytest

import shbake
from shbake import conventions as cv
from shbake.irradiance import (C1, C2, C3, C4, C5, a_hat, eval_quadratic_form, irradiance_coeffs,
                               quadratic_form)
from tests.helpers import brute_force_irradiance


def test_a_hat_published_values():
    # Ramamoorthi–Hanrahan 2001, eq. (8)-(9): π, 2π/3, π/4, 0, -π/24, 0, π/64
    for l, want in [(0, math.pi), (1, 2 * math.pi / 3), (2, math.pi / 4), (3, 0.0),
                    (4, -math.pi / 24), (5, 0.0), (6, math.pi / 64)]:
        assert math.isclose(a_hat(l), want, rel_tol=1e-14, abs_tol=1e-15), l


def test_a_hat_brute_force():
    """Â_l = 2π ∫_0^1 P_l(t) t dt, by Gauss–Legendre (exact for this polynomial), l <= 32."""
    t, w = np.polynomial.legendre.leggauss(40)
    t, w = 0.5 * (t + 1), 0.5 * w
    for l in range(33):
        p = np.polynomial.legendre.Legendre.basis(l)(t)
        assert math.isclose(a_hat(l), 2 * math.pi * np.sum(w * p * t), rel_tol=1e-11,
                            abs_tol=1e-13), l


def test_rh_constants():
    # the numbers printed in RH 2001 eq. (12), to 6 decimals; RH print c3 = 3√(5π)/16 =
    # 0.7431239 as 0.743125, so the tolerance is 2e-6 rather than half a unit (5e-7)
    for c, want in [(C1, 0.429043), (C2, 0.511664), (C3, 0.743125), (C4, 0.886227), (C5, 0.247708)]:
        assert abs(c - want) < 2e-6


def test_quadratic_form_matches_sh(rng):
    coeffs = rng.normal(size=(9, 3))
    n = rng.normal(size=(500, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    sh = shbake.SH(radiance=coeffs)
    assert np.allclose(eval_quadratic_form(quadratic_form(coeffs), n), sh.irradiance_at(n),
                       atol=1e-12)


def test_hemisphere_closed_form():
    """L = c above the equator: only l = 0 and odd l, and Â_odd>1 = 0, so the 9-term E is exact:
    E(n) = πc(1 + n_y)/2.  The bilinear map ramps over ±1 row at the equator (odd about it), so
    E(n) with n_y = 0 is exact and n_y = ±1 is off by O(δ²), δ = π/(H-1)."""
    h = 129
    img = np.zeros((h, 2 * h, 3), np.float32)
    img[: h // 2] = 1.0
    img[h // 2] = 0.5  # the equator row: the ramp is odd about θ = π/2
    for l_max in (2, 8):
        sh = shbake.bake(img, l_max=l_max)
        n = np.array([[1, 0, 0], [0, 0, 1], [-0.6, 0, 0.8]])
        assert np.allclose(sh.irradiance_at(n), math.pi / 2, rtol=1e-6)
        delta = math.pi / (h - 1)
        for ny in (1.0, -1.0):
            e = sh.irradiance_at([[0, ny, 0]])[0]
            assert np.allclose(e, math.pi * (1 + ny) / 2, atol=math.pi * delta ** 2)


@pytest.mark.slow
def test_irradiance_against_brute_force_cosine_integration(rng):
    img = rng.uniform(0, 1, (12, 24, 3)).astype(np.float32)
    n = rng.normal(size=(6, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    ref = brute_force_irradiance(img, n)
    # The truncation error of E falls like Σ_{l>L} Â_l²|L_l|²: on this noisy 12×24 map it was
    # measured at 1.2e-2 (L=2), 1.9e-3 (L=6), 5e-4 (L=12), 6e-5 (L=20) of max E, the same with
    # 256, 512 and 1024 midpoint rows (so the reference has converged).
    e20 = shbake.bake(img, l_max=20).irradiance_at(n)
    assert np.abs(e20 - ref).max() < 1.5e-4 * ref.max()
    e2 = shbake.bake(img, l_max=2).irradiance_at(n)
    assert np.abs(e2 - ref).max() < 0.025 * ref.max()


def test_irradiance_coeffs_shape_and_values(rng):
    c = rng.normal(size=(16, 3))
    e = irradiance_coeffs(c)
    for k in range(16):
        l, _ = cv.sh_lm(k)
        assert np.allclose(e[k], a_hat(l) * c[k])


def test_quadratic_form_needs_9():
    with pytest.raises(ValueError, match=r"needs 9 coefficients \(l_max >= 2\), got 4"):
        quadratic_form(np.zeros((4, 3)))

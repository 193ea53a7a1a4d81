"""The SH basis against independent references: Green's closed-form table, drjit.sh_eval,
orthonormality by an exact quadrature, parity, and the prefix property."""

import math

import numpy as np
import pytest

from shbake import backend
from shbake.basis import K, sh_eval, sh_eval_np
from shbake.conventions import n_coeffs, sh_index
from tests.helpers import sphere_rule

F32 = 2e-6  # float32 evaluation of values of size ~1


def unit(rng, n):
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def green_table(d):
    """Green 2003 / Sloan 2008 table for l <= 3, Condon–Shortley phase, written out by hand."""
    x, y, z = d.T
    p = math.pi
    return {
        (0, 0): 0.5 * math.sqrt(1 / p) + 0 * x,
        (1, -1): -0.5 * math.sqrt(3 / p) * y, (1, 0): 0.5 * math.sqrt(3 / p) * z,
        (1, 1): -0.5 * math.sqrt(3 / p) * x,
        (2, -2): 0.5 * math.sqrt(15 / p) * x * y, (2, -1): -0.5 * math.sqrt(15 / p) * y * z,
        (2, 0): 0.25 * math.sqrt(5 / p) * (3 * z * z - 1), (2, 1): -0.5 * math.sqrt(15 / p) * x * z,
        (2, 2): 0.25 * math.sqrt(15 / p) * (x * x - y * y),
        (3, -3): -0.25 * math.sqrt(35 / (2 * p)) * y * (3 * x * x - y * y),
        (3, -2): 0.5 * math.sqrt(105 / p) * x * y * z,
        (3, -1): -0.25 * math.sqrt(21 / (2 * p)) * y * (5 * z * z - 1),
        (3, 0): 0.25 * math.sqrt(7 / p) * z * (5 * z * z - 3),
        (3, 1): -0.25 * math.sqrt(21 / (2 * p)) * x * (5 * z * z - 1),
        (3, 2): 0.25 * math.sqrt(105 / p) * z * (x * x - y * y),
        (3, 3): -0.25 * math.sqrt(35 / (2 * p)) * x * (x * x - 3 * y * y),
    }


def test_closed_form_table(rng):
    d = unit(rng, 500)
    y = sh_eval_np(d, 3)
    for (l, m), ref in green_table(d).items():
        assert np.allclose(y[:, sh_index(l, m)], ref, atol=1e-14), (l, m)


def test_against_drjit_sh_eval(rng):
    import drjit as dr

    t = backend.arrays()
    d = unit(rng, 2000)
    ref = dr.sh_eval(t.Array3f(d.T.astype(np.float32)), 9)
    ours = sh_eval_np(d, 9)
    for k, r in enumerate(ref):
        assert np.abs(np.broadcast_to(np.asarray(r), (2000,)) - ours[:, k]).max() < F32, k


@pytest.mark.parametrize("l_max", [4, 12, 32])
def test_orthonormal_by_exact_quadrature(l_max):
    d, w = sphere_rule(l_max + 1)
    y = sh_eval_np(d, l_max)
    gram = (y * w[:, None]).T @ y
    assert np.abs(gram - np.eye(n_coeffs(l_max))).max() < 1e-11  # float64 rounding


def _drjit_eval(t, d, l_max):
    cols = [np.ascontiguousarray(d[:, i]) for i in range(3)]
    ys = sh_eval(*(t(c) for c in cols), l_max)
    return np.stack([np.broadcast_to(np.asarray(v, dtype=np.float64), (d.shape[0],)) for v in ys], -1)


@pytest.mark.slow
def test_drjit_accuracy_l32(rng):
    """The same recurrences in Dr.Jit: float64 to rounding level, float32 within its l·ε growth."""
    t = backend.arrays()
    d = unit(rng, 3000)
    d[:10] = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, 1, 0], [1e-4, 0, 1], [0, 1e-4, -1],
              [0.6, 0.8, 0], [0, 0.6, 0.8], [0.8, 0, 0.6], [-0.6, -0.8, 0]]
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32).astype(np.float64)
    ref = sh_eval_np(d, 32)  # float64 at the same (float32-representable) inputs
    scale = math.sqrt((2 * 32 + 1) / (4 * math.pi))  # max |Y_l^0| = √((2l+1)/4π)
    assert np.abs(_drjit_eval(t.Float64, d, 32) - ref).max() / scale < 1e-12
    # float32: forward-recurrence error grows ~linearly in l; bound 4·l·ε32 of the scale
    err32 = np.abs(_drjit_eval(t.Float, d.astype(np.float32), 32) - ref).max() / scale
    assert err32 < 4 * 32 * np.finfo(np.float32).eps
    # ... which is why reconstruction runs in float64 (shbake.reconstruct)


def test_parity(rng):
    d = unit(rng, 300)
    a, b = sh_eval_np(d, 10), sh_eval_np(-d, 10)
    for k in range(n_coeffs(10)):
        l = math.isqrt(k)
        assert np.allclose(b[:, k], (-1) ** l * a[:, k], atol=1e-13)


def test_lower_l_max_is_exact_prefix(rng):
    d = unit(rng, 200)
    assert np.array_equal(sh_eval_np(d, 3), sh_eval_np(d, 11)[:, :16])


def test_K_stable_product():
    for l in range(0, 12):
        for m in range(-l, l + 1):
            ref = math.sqrt((2 * l + 1) / (4 * math.pi) * math.factorial(l - abs(m))
                            / math.factorial(l + abs(m)))
            assert math.isclose(K(l, m), ref, rel_tol=1e-13)
    assert K(32, 32) > 0 and math.isfinite(K(32, 32))

"""Rotations of coefficients (shbake.frames): meaning (Mitsuba's envmap with to_world = R),
closed form of bands 0-1, group properties on random rotations (fixed seed), Euler helpers,
batching."""

import math

import numpy as np
import pytest

import shbake
from shbake import conventions as cv
from shbake.frames import (axis_angle, check_rotation, euler_zyz_to_matrix, matrix_to_euler_zyz,
                           rotate_coeffs, rotation_matrices)

F64 = 1e-11  # float64 rounding of the exact quadrature


def random_rotations(rng, n):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], 1)


def test_meaning_is_mitsuba_envmap_to_world(mi, rng):
    """bake(map).rotated(R) == projection of Mitsuba's envmap of the same map with to_world = R.
    Reference: Gauss product rule (400×800) over emitter.eval; the bilinear kinks are not
    aligned with its nodes after rotation, so it is good to ~1e-5·|L00| on this smooth map."""
    import drjit as dr

    base = rng.uniform(0.2, 1.0, (8, 16, 3))
    img = np.ascontiguousarray(np.kron(base, np.ones((4, 4, 1))), np.float32)  # 32×64, blocky
    r = random_rotations(rng, 1)[0]
    em = mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(img),
                       "to_world": mi.ScalarTransform4f(np.pad(r, ((0, 1), (0, 1))) + np.diag([0, 0, 0, 1.0]))})
    zn, zw = np.polynomial.legendre.leggauss(400)
    phi = (np.arange(800) + 0.5) * 2 * math.pi / 800
    z = np.repeat(zn, 800)
    s = np.sqrt(1 - z * z)
    d = np.stack([s * np.tile(np.cos(phi), 400), s * np.tile(np.sin(phi), 400), z], -1)
    si = dr.zeros(mi.SurfaceInteraction3f, d.shape[0])
    si.wi = mi.Vector3f(-d.T.astype(np.float32))
    lrad = np.asarray(em.eval(si)).T
    w = np.repeat(zw, 800) * (2 * math.pi / 800)
    ref = np.einsum("q,qk,qc->kc", w, shbake.sh_eval_np(d, 3), lrad)
    ours = shbake.bake(img, l_max=3).rotated(r).radiance
    err = np.abs(ours - ref).max() / abs(ref[0]).max()
    # measured 1.4e-4 with 200x400 nodes and 5e-5 with 400x800: the reference rule's own error
    # on the kinks of the bilinear map, which rotation leaves unaligned with its nodes
    assert err < 1e-4, err


def test_roll_by_quarter_is_rotation_about_y(rng):
    img = rng.uniform(0, 1, (20, 40, 3)).astype(np.float32)
    a = shbake.bake(img, l_max=6)
    b = shbake.bake(np.ascontiguousarray(np.roll(img, 10, axis=1)), l_max=6)
    assert np.abs(a.rotated(axis_angle([0, 1, 0], -90)).radiance - b.radiance).max() < 1e-6


def test_band_0_and_1_closed_form(rng):
    # Y_1 = k·P·(x, y, z) with P = [[0,-1,0],[0,0,1],[-1,0,0]] (order m = -1, 0, 1), so
    # Y_1(Rσ) = P R Pᵀ Y_1(σ): band 1 is a signed permutation of R's entries.
    p = np.array([[0, -1, 0], [0, 0, 1], [-1, 0, 0]], float)
    for r in random_rotations(rng, 5):
        b = rotation_matrices(r, 1)
        assert np.allclose(b[0], [[1.0]], atol=F64)
        assert np.allclose(b[1], p @ r @ p.T, atol=F64)


@pytest.mark.parametrize("l_max", [6, 32])
def test_group_properties(rng, l_max):
    r1, r2 = random_rotations(rng, 2)
    b1, b2, b12 = (rotation_matrices(r, l_max) for r in (r1, r2, r1 @ r2))
    binv = rotation_matrices(r1.T, l_max)
    bid = rotation_matrices(np.eye(3), l_max)
    for l in range(l_max + 1):
        eye = np.eye(2 * l + 1)
        assert np.abs(b1[l].T @ b1[l] - eye).max() < 1e-9  # (issue asks 1e-5 in float32)
        assert np.abs(b12[l] - b1[l] @ b2[l]).max() < 1e-9
        assert np.abs(binv[l] - b1[l].T).max() < 1e-9
        assert np.abs(bid[l] - eye).max() < 1e-9


def test_rotation_about_z_mixes_only_m_and_minus_m():
    phi = 0.7
    for l, b in enumerate(rotation_matrices(axis_angle([0, 0, 1], math.degrees(phi)), 5)):
        for m in range(-l, l + 1):
            row = b[m + l]
            nz = {j - l for j in np.flatnonzero(np.abs(row) > 1e-12)}
            assert nz <= {m, -m}
            assert math.isclose(row[m + l], math.cos(m * phi), abs_tol=1e-12)
            if m:
                assert math.isclose(abs(row[-m + l]), abs(math.sin(m * phi)), abs_tol=1e-12)


def test_irradiance_follows_rotation(rng):
    sh = shbake.SH(radiance=rng.normal(size=(cv.n_coeffs(4), 3)))
    r = random_rotations(rng, 1)[0]
    n = rng.normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert np.allclose(sh.rotated(r).irradiance_at(n @ r.T), sh.irradiance_at(n), atol=1e-10)


def test_batched_equals_single(rng):
    rs = random_rotations(rng, 7)
    c = rng.normal(size=(7, 16, 3))
    batch = rotate_coeffs(c, rs)
    for k in range(7):
        assert np.allclose(batch[k], rotate_coeffs(c[k], rs[k]), atol=1e-12)


def test_euler_round_trip(rng):
    for r in random_rotations(rng, 20):
        assert np.allclose(euler_zyz_to_matrix(*matrix_to_euler_zyz(r)), r, atol=1e-12)
    for a, b, g in [(30, 0, 0), (10, 0, 25), (40, 180, 0), (-20, 180, 70), (0, 0, 0)]:
        r = euler_zyz_to_matrix(a, b, g)
        a2, b2, g2 = matrix_to_euler_zyz(r)
        assert np.allclose(euler_zyz_to_matrix(a2, b2, g2), r, atol=1e-12)
        assert math.isclose(b2, b, abs_tol=1e-9) and g2 == 0.0
    r = euler_zyz_to_matrix(30, 45, 60)
    assert np.allclose(matrix_to_euler_zyz(r), (30, 45, 60), atol=1e-9)


def test_axis_angle_matches_mitsuba_and_normalizes(mi):
    axis = np.array([1.0, 2.0, -0.5])
    unit = axis / np.linalg.norm(axis)
    t = np.array(mi.ScalarTransform4f().rotate(mi.ScalarVector3f(unit), 37.0).matrix)[:3, :3]
    assert np.allclose(axis_angle(unit, 37.0), t, atol=1e-6)  # float32 in Mitsuba
    assert np.allclose(axis_angle(axis, 37.0), t, atol=1e-6)  # non-unit axis: normalized
    with pytest.raises(ValueError, match="non-zero 3-vector"):
        axis_angle([0, 0, 0], 10)


def test_non_rotations_refused_with_deviation():
    with pytest.raises(ValueError, match=r"max \|RᵀR - I\| = 3, det = 8"):
        check_rotation(2 * np.eye(3))
    with pytest.raises(ValueError, match=r"det = -1"):
        check_rotation(np.diag([1.0, 1.0, -1.0]))
    check_rotation(np.eye(3) + 1e-6)  # within 1e-4

"""The exact projection against independent references.

* Mitsuba's own ``emitter.eval``, integrated by a product Gauss rule aligned with the texel cells
  (exact for the piecewise-bilinear integrand up to float32 evaluation), with ``drjit.sh_eval``
  as the basis: independent of shbake's basis, mapping and weights.
* Closed forms: a constant map, a single texel, parity, a pixel shift (a rotation about y).
* A straightforward float64 numpy sum over all texels for large maps (float32 accumulation).
"""

import math

import numpy as np
import pytest

import shbake
from shbake import conventions as cv
from shbake.project import (band_matrices, gl_nodes_per_cell, project_latlong, project_latlong_reference,
                            theta_weights)
from tests.helpers import emitter_eval

#: the accuracy target of the issue: every coefficient within 1e-4·|L00| of the reference
TARGET = 1e-4


def mitsuba_quadrature(mi, img, l_max, nodes=6):
    """∫ L_mitsuba(ω) Y_lm(ω) dω with L from emitter.eval and Y from drjit.sh_eval.

    The integrand is smooth inside each cell between row centres (θ) and column centres (φ), so
    Gauss–Legendre per cell converges geometrically; 6×6 nodes reach float32 rounding.
    """
    import drjit as dr

    h, w, _ = img.shape
    t, wt = np.polynomial.legendre.leggauss(nodes)
    t, wt = 0.5 * (t + 1), 0.5 * wt
    dth, dph = math.pi / (h - 1), 2 * math.pi / w
    th = ((np.arange(h - 1)[:, None] + t) * dth).ravel()
    wth = np.tile(wt * dth, h - 1) * np.sin(th)
    ph = ((np.arange(w)[:, None] + 0.5 + t) * dph).ravel()  # cells between column centres
    wph = np.tile(wt * dph, w)
    T, P = np.meshgrid(th, ph, indexing="ij")
    d = np.stack(cv.angles_to_dir(T, P), -1).reshape(-1, 3)
    L = emitter_eval(mi, img, d)
    Y = dr.sh_eval(mi.Vector3f(d.T.astype(np.float32)), l_max)
    Y = np.stack([np.broadcast_to(np.asarray(y, np.float64), (d.shape[0],)) for y in Y], -1)
    wq = np.outer(wth, wph).ravel()
    return np.einsum("q,qk,qc->kc", wq, Y, L)


@pytest.mark.parametrize("shape,l_max", [((16, 32), 6), ((9, 18), 4), ((33, 66), 9)])
def test_matches_mitsuba_emitter_quadrature(mi, rng, shape, l_max):
    img = rng.uniform(0.0, 2.0, shape + (3,)).astype(np.float32)
    img[3, 5] = 40.0  # a bright texel, as real maps have
    ref = mitsuba_quadrature(mi, img, l_max)
    ours = shbake.bake(img, l_max=l_max).radiance
    assert np.abs(ours - ref).max() < TARGET * np.abs(ref[0]).max()
    # much tighter in fact: float32 emitter values and dr.sh_eval set the floor
    assert np.abs(ours - ref).max() < 2e-6 * np.abs(ref[0]).max()


def test_constant_map():
    c = np.array([0.5, 1.0, 2.0])
    img = np.broadcast_to(c, (32, 64, 3)).astype(np.float32)
    sh = shbake.bake(img, l_max=4)
    assert np.allclose(sh.radiance[0], 2 * math.sqrt(math.pi) * c, rtol=1e-6)
    assert np.abs(sh.radiance[1:]).max() < 1e-6 * c.max()  # float32 column sums of cos, sin
    n = np.array([[0, 1, 0], [1, 0, 0], [0.3, -0.4, 0.5]])
    assert np.allclose(sh.irradiance_at(n), math.pi * c, rtol=1e-6)


def test_single_texel_closed_form():
    """One texel T at (j, i): L = T·h_j(θ)·g_i(φ); L00 and the l=1 terms in closed form."""
    h, w, j, i = 17, 34, 5, 9
    img = np.zeros((h, w, 3), np.float32)
    img[j, i] = 1.0
    sh = shbake.bake(img, l_max=1)
    dth, dph = math.pi / (h - 1), 2 * math.pi / w
    th, ph = j * dth, (i + 0.5) * dph
    sinc2 = lambda x: (math.sin(x) / x) ** 2
    g0 = dph  # ∫ g_i dφ
    g1 = dph * sinc2(dph / 2)  # ∫ g_i e^{iφ} dφ = g1 e^{iφ_i}
    h_sin = math.sin(th) * dth * sinc2(dth / 2)  # ∫ h_j sin θ dθ
    h_cos_sin = 0.5 * math.sin(2 * th) * dth * sinc2(dth)  # ∫ h_j cos θ sin θ dθ
    h_sin2 = 0.5 * dth - 0.5 * math.cos(2 * th) * dth * sinc2(dth)  # ∫ h_j sin² θ dθ
    k1 = 0.5 * math.sqrt(3 / math.pi)
    ex = g1 * math.sin(ph) * h_sin2  # ∫ x: x = sin φ sin θ
    ey = g0 * h_cos_sin  # ∫ y: y = cos θ
    ez = -g1 * math.cos(ph) * h_sin2  # ∫ z: z = -cos φ sin θ
    ref = [0.5 / math.sqrt(math.pi) * g0 * h_sin, -k1 * ey, k1 * ez, -k1 * ex]
    assert np.allclose(sh.radiance[:, 0], ref, rtol=1e-5, atol=1e-9)


def test_parity_antipodal_map(rng):
    """T'(d) = T(-d) (rows flipped, columns rolled by W/2) gives C'_lm = (-1)^l C_lm."""
    img = rng.uniform(0, 1, (24, 48, 3)).astype(np.float32)
    anti = np.ascontiguousarray(np.roll(img[::-1], 24, axis=1))
    a, b = shbake.bake(img, l_max=7).radiance, shbake.bake(anti, l_max=7).radiance
    sign = (-1.0) ** cv.band_of_index(7)
    assert np.abs(b - sign[:, None] * a).max() < 1e-6 * abs(a[0]).max()


def test_pixel_shift_is_rotation_about_y(rng):
    """Rolling W/4 columns moves direction d to (-z, y, x): band 1 is the dipole vector
    (C_1,-1, C_10, C_11) ∝ (-y, z, -x), and each band's energy is invariant."""
    img = rng.uniform(0, 1, (20, 40, 3)).astype(np.float32)
    a = shbake.bake(img, l_max=5).radiance
    b = shbake.bake(np.ascontiguousarray(np.roll(img, 10, axis=1)), l_max=5).radiance
    vec = lambda c: np.array([-c[3], -c[1], c[2]])  # (x, y, z) components
    va, vb = vec(a), vec(b)
    assert np.allclose(vb, np.array([-va[2], va[1], va[0]]), atol=1e-6 * abs(a[0]).max())
    for l in range(6):
        sl = slice(l * l, (l + 1) ** 2)
        assert np.allclose((a[sl] ** 2).sum(0), (b[sl] ** 2).sum(0), rtol=1e-5, atol=1e-12)


def test_lower_l_max_is_prefix(rng):
    img = rng.uniform(0, 1, (16, 32, 3)).astype(np.float32)
    lo, hi = shbake.bake(img, l_max=2).radiance, shbake.bake(img, l_max=8).radiance
    assert np.allclose(lo, hi[:9], rtol=1e-12, atol=1e-14)  # float64 rounding only


def test_roundtrip_band_limited_map_converges_second_order():
    """Sample a known band-limited function at texel centres and project back: the bilinear
    interpolant differs from it by O(h²), so the error falls ~4× per doubling of resolution."""
    l_max = 4
    coeffs = np.random.default_rng(7).normal(size=(cv.n_coeffs(l_max), 3))
    coeffs[0] += 5.0
    errs = []
    for h in (32, 64, 128):
        d = cv.latlong_directions(2 * h, h)
        y = shbake.sh_eval_np(d, l_max)
        img = (y @ coeffs).astype(np.float32)
        errs.append(np.abs(shbake.bake(img, l_max=l_max).radiance - coeffs).max())
    assert errs[2] < 2e-3 * abs(coeffs).max()
    assert 3.0 < errs[0] / errs[1] < 5.0 and 3.0 < errs[1] / errs[2] < 5.0


@pytest.mark.slow  # a 4096×2048 map, and its float64 reference sum
def test_large_map_float32_accumulation(rng):
    """4096×2048: Dr.Jit's float32 partial sums stay within the 1e-4·|L00| target."""
    img = (rng.uniform(0, 1, (2048, 4096, 3)) ** 8 * 50).astype(np.float32)
    ours = shbake.bake(img, l_max=2).radiance
    ref = project_latlong_reference(img, 2)
    err = np.abs(ours - ref).max() / np.abs(ref[0]).max()
    assert err < TARGET
    assert err < 1e-6  # measured ~1e-7: float32 sums of 4096/16 terms, then of 16 partial sums


def test_theta_quadrature_converged():
    for h, l_max in [(3, 32), (16, 32), (64, 8), (2048, 2)]:
        n = gl_nodes_per_cell(h, l_max)
        a, b = theta_weights(h, l_max), theta_weights(h, l_max, nodes=2 * n)
        assert np.abs(a - b).max() < 1e-13, (h, l_max)


def test_native_frame_matrices_orthogonal():
    for l, r in enumerate(band_matrices(cv.NATIVE_FROM_WORLD, 10)):
        assert np.allclose(r @ r.T, np.eye(2 * l + 1), atol=1e-12)


def test_bake_validates_l_max():
    img = np.ones((4, 8, 3), np.float32)
    with pytest.raises(ValueError, match=r"bake\(\): l_max must be in \[0, 32\], got 33"):
        shbake.bake(img, l_max=33)
    with pytest.raises(ValueError, match=r"bake\(\): l_max must be an integer"):
        shbake.bake(img, l_max="2")


def test_projection_counts_negative_values_in_its_own_pass(rng, monkeypatch):
    """bake()'s negative-pixel policy takes its count from the projection kernel (no second
    pass over the map): the count equals numpy's, NaN is not counted, and it survives the
    row-block partition of large maps (forced here by a small launch size)."""
    import shbake.project as pj

    img = rng.normal(0.3, 0.5, (40, 80, 3)).astype(np.float32)
    img[3, 7, 1] = np.nan
    img[5, 9, 0] = -0.0  # not < 0
    want = int(np.count_nonzero(img < 0))
    for launch in (pj._PIXELS_PER_LAUNCH, 80 * 7):  # one launch, then 6 row blocks
        monkeypatch.setattr(pj, "_PIXELS_PER_LAUNCH", launch)
        got = []
        coeffs = project_latlong(np.nan_to_num(img, nan=0.0), 2, got)
        assert got == [int(np.count_nonzero(np.nan_to_num(img, nan=0.0) < 0))]
        assert np.array_equal(coeffs, project_latlong(np.nan_to_num(img, nan=0.0), 2))
        got = []
        project_latlong(img, 2, got)
        assert got == [want]
    # and bake() records the same count, clamping when asked
    clean = np.nan_to_num(img, nan=0.0)
    with pytest.warns(shbake.NegativePixelsWarning, match=f"{int(np.count_nonzero(clean < 0))} negative"):
        sh = shbake.bake(clean)
    assert sh.source.negative_pixels == int(np.count_nonzero(clean < 0))
    clamped = shbake.bake(clean, clamp_negative=True)
    assert clamped.source.negative_clamped == sh.source.negative_pixels
    assert np.array_equal(clamped.radiance, shbake.bake(np.maximum(clean, 0)).radiance)


def test_luminance_above_keeps_colour_below_and_luminance_above(rng):
    """``luminance_above=2`` sums |m| > 2 in luminance only (bake's truncation figure reads no
    more): the bands up to 2 are bit-identical to the full projection (the same running sums in
    the same order), and every coefficient above has the luminance of the float64 reference
    within 1e-6·|L00| (float32 running sums, as test_large_map_float32_accumulation)."""
    from shbake.color import luminance_coeffs

    img = rng.uniform(0, 1, (33, 64, 3)).astype(np.float32) * np.array([1.0, 0.5, 2.0], np.float32)
    img[5, 9] = (40.0, 10.0, 1.0)  # a sun: strong high bands, in colour
    full, part = project_latlong(img, 8), project_latlong(img, 8, luminance_above=2)
    assert np.array_equal(part[:9], full[:9])
    ref = luminance_coeffs(project_latlong_reference(img, 8))
    scale = abs(ref[0])
    assert np.abs(luminance_coeffs(part) - ref).max() < 1e-6 * scale
    # and the colour above is not kept: the option really skips those sums
    assert np.abs(part[9:] - full[9:]).max() > 1e-3 * scale
    neg_full, neg_part = [], []
    project_latlong(img - 0.5, 8, neg_full), project_latlong(img - 0.5, 8, neg_part, 2)
    assert neg_full == neg_part and neg_full[0] > 0

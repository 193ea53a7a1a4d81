"""The lat-long mapping and coefficient order, pinned against Mitsuba's own envmap emitter.

Tolerances: Mitsuba evaluates in float32, so values agree to ~1e-6 relative (we allow 1e-5).
"""

import math

import numpy as np
import pytest

from shbake import conventions as cv
from tests.helpers import emitter_eval

F32 = 1e-5  # float32 evaluation inside Mitsuba (directions, bilinear weights)


def test_index_roundtrip():
    k = 0
    for l in range(cv.L_MAX_LIMIT + 1):
        for m in range(-l, l + 1):
            assert cv.sh_index(l, m) == k and cv.sh_lm(k) == (l, m)
            k += 1
    assert k == cv.n_coeffs(cv.L_MAX_LIMIT)
    with pytest.raises(ValueError, match=r"m must be in \[-2, 2\], got 3"):
        cv.sh_index(2, 3)


def test_check_l_max_messages():
    with pytest.raises(ValueError, match=r"bake\(\): l_max must be in \[0, 32\], got -1"):
        cv.check_l_max(-1)
    with pytest.raises(ValueError, match=r"l_max must be an integer in \[0, 32\], got 2.5"):
        cv.check_l_max(2.5)
    with pytest.raises(ValueError):
        cv.check_l_max(True)


def test_mapping_closed_form_points():
    # u=0: -z; u=1/4: +x; u=1/2: +z; u=3/4: -x (on the equator); v=0 is +y, v=1 is -y
    for u, want in [(0.0, (0, 0, -1)), (0.25, (1, 0, 0)), (0.5, (0, 0, 1)), (0.75, (-1, 0, 0))]:
        assert np.allclose(cv.uv_to_dir(u, 0.5), want, atol=1e-15)
    assert np.allclose(cv.uv_to_dir(0.3, 0.0), (0, 1, 0), atol=1e-15)
    assert np.allclose(cv.uv_to_dir(0.3, 1.0), (0, -1, 0), atol=1e-15)


def test_mapping_inverse(rng):
    u, v = rng.uniform(0, 1, 1000), rng.uniform(0.01, 0.99, 1000)
    u2, v2 = cv.dir_to_uv(*cv.uv_to_dir(u, v))
    assert np.allclose(u2, u, atol=1e-12) and np.allclose(v2, v, atol=1e-12)


def test_texel_rows_on_poles_columns_at_centres():
    d = cv.latlong_directions(8, 4)
    assert np.allclose(d[0], (0, 1, 0)) and np.allclose(d[-1], (0, -1, 0))
    u, v = cv.dir_to_uv(*d[1].T)
    assert np.allclose(u, (np.arange(8) + 0.5) / 8) and np.allclose(v, 1 / 3)


def test_lookup_matches_mitsuba_emitter(mi, rng):
    """Our reference interpolant == Mitsuba's envmap at random directions (any W, H)."""
    for h, w in [(8, 16), (5, 10), (3, 6), (4, 1)]:
        img = rng.uniform(0.1, 1.0, (h, w, 3)).astype(np.float32)
        d = rng.normal(size=(4000, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        ours = cv.latlong_lookup(img, *d.T)
        assert np.abs(ours - emitter_eval(mi, img, d)).max() < F32


def test_pixel_shift_single_texel(mi):
    """A single bright texel is seen at its own centre direction and nowhere half a texel on."""
    h, w = 9, 18
    for j, i in [(4, 0), (2, 7), (6, 17)]:
        img = np.zeros((h, w, 3), np.float32)
        img[j, i] = (1.0, 2.0, 3.0)
        centre = np.array(cv.uv_to_dir(*cv.texel_uv(i, j, w, h)))
        assert np.allclose(emitter_eval(mi, img, centre[None])[0], (1, 2, 3), rtol=F32)
        # the next texel centres see nothing; half way the value is halved (bilinear)
        for di, dj in [(1, 0), (-1, 0), (0, 1), (0, -1)]:
            nb = np.array(cv.uv_to_dir(*cv.texel_uv((i + di) % w, j + dj, w, h)))
            assert np.abs(emitter_eval(mi, img, nb[None])).max() < F32
        half = np.array(cv.uv_to_dir(*cv.texel_uv(i + 0.5, j, w, h)))
        assert np.allclose(emitter_eval(mi, img, half[None])[0], (0.5, 1.0, 1.5), rtol=1e-4)


def test_seam_wraps(mi):
    """Between column W-1 and column 0 (u = 0, direction -z) the lookup blends both."""
    h, w = 5, 10
    img = np.zeros((h, w, 3), np.float32)
    img[2, 0], img[2, w - 1] = 1.0, 3.0
    seam = np.array(cv.uv_to_dir(0.0, 0.5))
    assert np.allclose(seam, (0, 0, -1))
    assert np.allclose(emitter_eval(mi, img, seam[None])[0], 2.0, rtol=F32)
    assert np.allclose(cv.latlong_lookup(img, *seam), 2.0)


def test_pole_rows(mi, rng):
    """Row 0 is the +y pole itself: Mitsuba interpolates it in u there, as our lookup does."""
    h, w = 6, 12
    img = rng.uniform(0.2, 1.0, (h, w, 3)).astype(np.float32)
    eps = 1e-7
    for u in (0.1, 0.37, 0.8):
        d = np.array(cv.uv_to_dir(u, eps))
        ref = cv.latlong_lookup(img, *d)
        assert np.allclose(emitter_eval(mi, img, d[None])[0], ref, rtol=1e-4)
        col = u * w - 0.5
        c0 = math.floor(col)
        f = col - c0
        row0 = (1 - f) * img[0, c0 % w] + f * img[0, (c0 + 1) % w]
        assert np.allclose(ref, row0, rtol=1e-5)


def test_two_row_maps_are_refused(mi, rng):
    """Mitsuba does not follow its own mapping for 2-row images, so shbake refuses them."""
    import shbake

    img = rng.uniform(0.1, 1.0, (2, 4, 3)).astype(np.float32)
    d = rng.normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # the fact behind the refusal: the 2-row lookup is not the bilinear mapping
    assert np.abs(cv.latlong_lookup(img, *d.T) - emitter_eval(mi, img, d)).max() > 0.1
    with pytest.raises(shbake.InputError, match=r"at least 3 rows .* got 4x2"):
        shbake.bake(img)


def test_scene_file_envmap_matches_read_exr(mi, rng, tmp_path):
    """scenes/envmap.xml loads the file through Mitsuba's own reader; shbake's read_exr and
    lookup of the same file (with non-Rec.709 chromaticities, half pixels) agree with it."""
    import drjit as dr

    import shbake
    from tests.helpers import ROOT, write_exr

    img = rng.uniform(0.1, 3.0, (8, 16, 3)).astype(np.float16)
    path = write_exr(tmp_path / "env.exr", {"RGB": img},
                     {"chromaticities": (0.708, 0.292, 0.170, 0.797, 0.131, 0.046, 0.3127, 0.3290)})
    scene = mi.load_file(f"{ROOT}/scenes/envmap.xml", envmap=path)
    em = scene.emitters()[0]
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    si = dr.zeros(mi.SurfaceInteraction3f, d.shape[0])
    si.wi = mi.Vector3f(-d.T.astype(np.float32))
    ref = np.asarray(em.eval(si)).T
    ours = cv.latlong_lookup(shbake.read_exr(path).pixels, *d.T)
    assert np.abs(ours - ref).max() < F32 * np.abs(ref).max()

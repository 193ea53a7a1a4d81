"""The batched SH basis (shbake.fitbasis) against Mitsuba's own path integrator.

The reference for basis function k is what shbake.fit renders: Mitsuba's ``path`` integrator
under the envmap of Y_k's positive part minus that of its negative part, here at a fine map
(512 rows, :data:`REF_ROWS`), where the bilinear map differs from Y_k by at most
:data:`INTERP_ERR` (1.8e-5 for l <= 2; measured over 2·10⁵ random directions, and checked by
a test; 1.2e-3 at fit.BASIS_HEIGHT = 64): at most 0.1 σ of the noise in every block (checked
in the test), so it moves the χ² below by a non-centrality of at most 0.01 per block.  Both
sides are rendered in :data:`PASSES` independent passes (fixed seeds, disjoint between the
two), 16x16, one view.

**The statistic.**  Per pixel, the channels' sum; per 4x4 block of pixels, the difference D_b
of the two pass means' block sums, and its variance V_b = Σ_pixels (s²_ours/P + s²_ref/P) from
the pass-to-pass sample variances.  Blocks and passes are independent, V_b is estimated from
16·(P-1) = 112 degrees of freedom per side (close to exact), so Σ_b D_b²/V_b is χ² with B
degrees of freedom (B: blocks with any noise).  It must lie below the χ²_B quantile 1 - 10⁻⁴.
Blocks with no noise (the background, hidden) must agree exactly (both 0).  The controls (a
swapped basis function, a wrong sign, the envmap's rotation ignored) must exceed that bound.
Measured at these seeds: the 17 χ² lie in 7.4 .. 29.1 on 16 blocks (bound 45.9), summing to
296 over 272 degrees of freedom; a swapped Y_1^±1 gives ~4·10⁴.
"""

import os

import numpy as np
import pytest
from scipy import stats

import shbake
from shbake import backend, fitbasis
from shbake.basis import sh_eval_np
from shbake.conventions import latlong_lookup
from shbake.fit import basis_maps
from shbake.render import load_file
from tests.test_fit import scene_xml
from tests.test_fit_lights import PLANE

SIZE = 16
PASSES = 8
SPP = 64
REF_ROWS = 512
#: Per k, a bound on |the bilinear REF_ROWS-row map of Y_k - Y_k| (module docstring; k = 0:
#: rounding only, as the float32 map adds ~3e-8 to every k).
INTERP_ERR = (1e-7, 2.4e-6, 4.8e-6, 4.8e-6, 1.3e-5, 1.3e-5, 1.8e-5, 1.6e-5, 1.6e-5)
BLOCK = 4
Y00 = 0.5 / np.sqrt(np.pi)
#: χ² tail probability of the bound.
ALPHA = 1e-4
#: A rotation about a unit axis and a scale, for the envmap's frame.
ROTATED = ('<float name="scale" value="2"/><transform name="to_world">'
           '<rotate x="0.6" y="0.8" angle="50"/></transform>')
#: (extra geometry, max_depth, hide_emitters, envmap properties, basis functions k compared)
CASES = {
    "sphere": ("", 2, True, "", (0, 1, 3, 8)),
    "sphere+plane": (PLANE, 2, True, "", (0, 1, 8)),
    "interreflection, depth 3, background shown": (PLANE, 3, False, "", (0, 1, 3, 8)),
    "unbounded depth (Russian roulette)": (PLANE, -1, True, "", (0, 8)),
    "rotated, scaled envmap, background shown": ("", 2, False, ROTATED, (0, 1, 3, 8)),
}


def write_scene(folder, extra="", depth=2, hide=True, env_props="", film="rgba") -> str:
    xml = scene_xml(["+z"], SIZE, extra)
    xml = xml.replace('name="max_depth" value="2"', f'name="max_depth" value="{depth}"')
    xml = xml.replace('name="hide_emitters" value="true"',
                      f'name="hide_emitters" value="{str(hide).lower()}"')
    xml = xml.replace('<string name="filename" value="$envmap"/>',
                      '<string name="filename" value="$envmap"/>' + env_props)
    xml = xml.replace('value="rgba"', f'value="{film}"')
    path = os.path.join(folder, f"scene{abs(hash(xml))}.xml")
    with open(path, "w", encoding="utf-8") as f:
        f.write(xml)
    return path


@pytest.fixture(scope="module")
def flat_env(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("env") / "flat.exr")
    shbake.write_exr(path, np.ones((8, 16, 3), np.float32))
    return path


def ours(path, env, seed0=100, l_max=2):
    """(PASSES, N, H, W, 3): the batched basis, one render per pass."""
    sc = load_file(path, envmap=env)
    return np.stack([fitbasis.render_basis(sc, l_max, SPP, seed0 + q)[0] for q in range(PASSES)])


def mitsuba_basis(mi, path, folder, k, seed0=5000):
    """(PASSES, H, W, 3): Mitsuba's path integrator under max(0, Y_k) minus under max(0, -Y_k)
    (as shbake.fit renders a basis function), at a REF_ROWS-row map."""
    ys = basis_maps(2, REF_ROWS)
    out = []
    for sign in (1.0, -1.0):
        env = os.path.join(folder, f"y{k}{'+' if sign > 0 else '-'}.exr")
        shbake.write_exr(env, np.repeat(np.maximum(0.0, sign * ys[k])[..., None], 3, -1)
                         .astype(np.float32))
        sc = load_file(path, envmap=env)
        out.append(np.stack([np.array(mi.render(sc, spp=SPP, seed=seed0 + q), np.float64)[..., :3]
                             for q in range(PASSES)]))
    return out[0] - out[1]


def blocks_of(img):
    """(H, W) -> (H/BLOCK, W/BLOCK) block sums."""
    n = SIZE // BLOCK
    return img.reshape(n, BLOCK, n, BLOCK).sum((1, 3))


def chi2(a, b):
    """(χ², blocks, the largest |D| of noiseless blocks, the blocks' σ) of the module
    docstring's statistic for pass stacks a, b (P, H, W, 3)."""
    a, b = a.sum(-1), b.sum(-1)
    d = blocks_of(a.mean(0) - b.mean(0))
    v = blocks_of(a.var(0, ddof=1) / len(a) + b.var(0, ddof=1) / len(b))
    noisy = v > 0
    exact = float(np.abs(d[~noisy]).max()) if (~noisy).any() else 0.0
    return float((d[noisy] ** 2 / v[noisy]).sum()), int(noisy.sum()), exact, np.sqrt(v)


def bound(blocks):
    return float(stats.chi2.ppf(1.0 - ALPHA, blocks))


@pytest.fixture(scope="module")
def renders(tmp_path_factory, flat_env, mi):
    """Per case: the scene, our passes and Mitsuba's per compared k."""
    out = {}
    for name, (extra, depth, hide, props, ks) in CASES.items():
        folder = str(tmp_path_factory.mktemp("case"))
        path = write_scene(folder, extra, depth, hide, props)
        out[name] = (path, ours(path, flat_env),
                     {k: mitsuba_basis(mi, path, folder, k) for k in ks})
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_the_batched_basis_is_mitsuba_s_path_integrator(renders, case):
    _, b, refs = renders[case]
    for k, r in refs.items():
        c, blocks, exact, sigma = chi2(b[:, k], r)
        assert exact == 0.0, (case, k, exact)
        # the reference map's interpolation error: a pixel is the mean escaping throughput
        # times the map (times s), so it is off by at most INTERP_ERR · (its Y_00 image)/Y_00;
        # at most 0.1 σ in every block, it moves the χ² by a non-centrality <= 0.01 per block
        bias = INTERP_ERR[k] * blocks_of(b[:, 0].mean(0).sum(-1)) / Y00
        assert (bias <= 0.1 * sigma).all(), (case, k, float((bias / (sigma + 1e-30)).max()))
        assert c < bound(blocks), (case, k, c, blocks, bound(blocks))


def test_the_reference_maps_are_that_close_to_y(rng):
    d = rng.normal(size=(200_000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ys = basis_maps(2, REF_ROWS)
    exact = sh_eval_np(d, 2)
    for k in range(9):
        interp = latlong_lookup(ys[k][..., None], d[:, 0], d[:, 1], d[:, 2])[..., 0]
        assert np.abs(interp - exact[:, k]).max() <= INTERP_ERR[k], k


def test_the_statistic_sees_a_swapped_basis_function_or_a_wrong_sign(renders):
    _, b, refs = renders["sphere"]
    for mine, theirs in ((3, 1), (1, 3)):  # Y_1^1 (-x) for Y_1^-1 (-y), and back
        c, blocks, _, _ = chi2(b[:, mine], refs[theirs])
        assert c > 10 * bound(blocks), (mine, theirs, c)
    c, blocks, _, _ = chi2(-b[:, 1], refs[1])
    assert c > 10 * bound(blocks), c
    _, b, refs = renders["interreflection, depth 3, background shown"]
    for k in (0, 1, 3):  # 5 % too dark is seen too (Y_2^2's image here is mostly noise)
        c, blocks, _, _ = chi2(b[:, k], refs[k] * 0.95)
        assert c > bound(blocks), (k, c)


def test_the_statistic_sees_the_envmap_s_rotation_ignored(renders, tmp_path, flat_env):
    _, _, refs = renders["rotated, scaled envmap, background shown"]
    plain = write_scene(str(tmp_path), "", 2, False, '<float name="scale" value="2"/>')
    b = ours(plain, flat_env)  # the basis in the world frame, not the envmap's
    for k in (1, 3, 8):
        c, blocks, _, _ = chi2(b[:, k], refs[k])
        assert c > 10 * bound(blocks), (k, c)


def pixel_rays(mi, sensor, sub: int = 16):
    """(H, W, sub², 3) world directions of a sub x sub grid of film positions in every pixel
    (the box filter's jitter is uniform over the pixel), and (H, W) whether any hits."""
    import drjit as dr

    j = (np.arange(sub) + 0.5) / sub
    py, px = np.meshgrid(np.arange(SIZE), np.arange(SIZE), indexing="ij")
    jy, jx = np.meshgrid(j, j, indexing="ij")
    x = (px[..., None] + jx.reshape(-1)) / SIZE
    y = (py[..., None] + jy.reshape(-1)) / SIZE
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(x.reshape(-1), y.reshape(-1)),
                               mi.Point2f(0.5, 0.5))
    return ray, np.array(dr.ravel(ray.d)).reshape(-1, 3).reshape(SIZE, SIZE, sub * sub, 3)


def test_the_background_is_the_basis_at_the_view_rays(mi, tmp_path, flat_env):
    """hide_emitters false: a background pixel is the mean of s·Y_k(T⁻¹ d) over its rays,
    computed here on a 16x16 grid of rays per pixel (the box filter); ours is the mean of SPP
    jittered rays: σ = (the grid's std of s·Y_k over the pixel) / √SPP.  Every background pixel
    (none of its grid rays, nor its neighbours', meets the sphere) is within 5σ + 1e-6 (float32),
    for every k of l_max 2."""
    path = write_scene(str(tmp_path), "", 2, False, ROTATED)
    sc = load_file(path, envmap=flat_env)
    spp = 256
    b = fitbasis.render_basis(sc, 2, spp, 7)[0]  # (N, H, W, 3)
    ray, d = pixel_rays(mi, sc.sensors()[0])
    hit = np.array(sc.ray_intersect(ray).is_valid()).reshape(SIZE, SIZE, -1).any(-1)
    near = hit.copy()
    for ax in (0, 1):
        for s in (1, -1):
            near |= np.roll(hit, s, axis=ax)
    bg = ~near
    assert bg.sum() >= 20  # the corners: the sphere fills most of the view
    inv, scale = fitbasis.environment_frame(sc)
    assert scale == 2.0
    y = scale * sh_eval_np(d @ inv[:3, :3].T, 2)  # (H, W, sub², N)
    mean, sigma = y.mean(2), y.std(2) / np.sqrt(spp)
    for c in range(3):
        err = np.abs(np.moveaxis(b[..., c], 0, -1) - mean)[bg]
        assert (err <= 5 * sigma[bg] + 1e-6).all(), float((err / (sigma[bg] + 1e-9)).max())


@pytest.mark.parametrize("depth, hide", [(1, True), (0, False)])
def test_nothing_is_seen_without_bounces(tmp_path, flat_env, depth, hide):
    """max_depth 1 with the environment hidden (the camera sees only surfaces, which emit
    nothing), and max_depth 0 (Mitsuba's path integrator returns nothing): every basis image 0."""
    sc = load_file(write_scene(str(tmp_path), PLANE, depth, hide), envmap=flat_env)
    assert not np.any(fitbasis.render_basis(sc, 2, 16, 0))


def test_max_depth_1_shows_only_the_background(tmp_path, flat_env):
    sc = load_file(write_scene(str(tmp_path), "", 1, False), envmap=flat_env)
    b = fitbasis.render_basis(sc, 1, 16, 0)[0]
    centre = b[:, SIZE // 2 - 2:SIZE // 2 + 2, SIZE // 2 - 2:SIZE // 2 + 2]
    assert not centre.any()  # the sphere, which reflects nothing at depth 1
    assert np.allclose(b[0, 0, 0], 0.5 / np.sqrt(np.pi), rtol=1e-6)  # Y_00 in the corner


def test_the_layout_and_an_rgb_film(tmp_path, flat_env):
    assert fitbasis.aov_names(1)[:4] == ["Y0.R", "Y0.G", "Y0.B", "Y1.R"]
    assert len(fitbasis.aov_names(2)) == 27
    a = fitbasis.render_basis(load_file(write_scene(str(tmp_path)), envmap=flat_env), 2, 16, 3)
    rgb = load_file(write_scene(str(tmp_path), film="rgb"), envmap=flat_env)
    b = fitbasis.render_basis(rgb, 2, 16, 3)
    assert a.shape == (1, 9, SIZE, SIZE, 3) and a.dtype == np.float64
    # the same samples (alpha draws no random numbers); the film's weight division rounds
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    # the colour is the albedo's (0.8, 0.7, 0.6) times the scalar basis
    px = a[0, 0, SIZE // 2, SIZE // 2]
    np.testing.assert_allclose(px / px[0], [1.0, 0.7 / 0.8, 0.6 / 0.8], rtol=1e-5)


def test_the_settings_are_the_scene_s(tmp_path, flat_env):
    sc = load_file(write_scene(str(tmp_path), "", 3, False), envmap=flat_env)
    assert fitbasis.integrator_settings(sc) == {"max_depth": 3, "rr_depth": 5,
                                                "hide_emitters": False}
    sc = load_file(write_scene(str(tmp_path), "", -1, True), envmap=flat_env)
    assert fitbasis.integrator_settings(sc)["max_depth"] == -1


def test_another_integrator_is_refused_in_one_line(tmp_path, flat_env):
    path = write_scene(str(tmp_path))
    with open(path, encoding="utf-8") as f:
        xml = f.read().replace('<integrator type="path">', '<integrator type="direct">')
    xml = xml.replace('<integer name="max_depth" value="2"/>', "")
    with open(path, "w", encoding="utf-8") as f:
        f.write(xml)
    sc = load_file(path, envmap=flat_env)
    with pytest.raises(shbake.InputError) as e:
        fitbasis.render_basis(sc, 2, 4, 0, name=path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(path) and "DirectIntegrator" in msg, msg


def test_a_non_rotation_to_world_is_refused(tmp_path, flat_env):
    sheared = '<transform name="to_world"><scale x="2"/></transform>'
    sc = load_file(write_scene(str(tmp_path), "", 2, True, sheared), envmap=flat_env)
    with pytest.raises(shbake.InputError, match=r"to_world is not a rotation"):
        fitbasis.render_basis(sc, 2, 4, 0)


def test_bad_arguments_are_refused(tmp_path, flat_env):
    sc = load_file(write_scene(str(tmp_path)), envmap=flat_env)
    with pytest.raises(shbake.UsageError, match=r"spp=0"):
        fitbasis.render_basis(sc, 2, 0, 0)
    with pytest.raises(shbake.UsageError, match=r"sensor 3 is not"):
        fitbasis.render_basis(sc, 2, 4, 0, sensors=[3])
    with pytest.raises(shbake.UsageError):
        fitbasis.render_basis(sc, -1, 4, 0)

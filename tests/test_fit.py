"""Lighting fitted from images of known geometry (shbake.fit), against shbake's exact bake of the
map that lit the images.

The images are Mitsuba renders (fixed seeds) of a floating diffuse sphere (coloured albedo)
lit by an analytic sky band-limited to l <= 2 (so the exact bake's 9 coefficients are the
whole lighting and the fit has no truncation to absorb), 32x32, 128 spp (64 for the
one-sided view).  The fit renders its own basis at other seeds; every tolerance is stated
against the noise the fit reports or derives from it.
"""

import json
import re
import math
import os

import numpy as np
import pytest

import shbake
from shbake import backend
from shbake.conventions import latlong_directions
from shbake.irradiance import a_hat_per_index
from shbake.render import load_file
from tests.helpers import run_cli

SIZE = 32
#: Camera origin and up vector of each view (the sphere of radius 1 at the origin).
VIEWS = {"+z": ("0, 0, 3.6", "0, 1, 0"), "+x": ("3.6, 0, 0", "0, 1, 0"),
         "-z": ("0, 0, -3.6", "0, 1, 0"), "-x": ("-3.6, 0, 0", "0, 1, 0"),
         "+y": ("0, 3.6, 0", "0, 0, 1"), "-y": ("0, -3.6, 0", "0, 0, 1")}
#: χ²_9 quantiles 0.001 and 0.999: the Mahalanobis distance of nine Gaussian errors from their
#: covariance lies between them with probability 0.998.
CHI2_9 = (1.152, 27.88)


def scene_xml(views, size: int = SIZE, extra: str = "") -> str:
    """scenes/sphere.xml with one sensor per view (in order), the film at ``size``."""
    sensors = "".join(f"""
    <sensor type="perspective">
        <float name="fov" value="34"/>
        <transform name="to_world"><lookat origin="{VIEWS[v][0]}" target="0, 0, 0"
            up="{VIEWS[v][1]}"/></transform>
        <sampler type="independent"><integer name="sample_count" value="16"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="{size}"/><integer name="height" value="{size}"/>
            <string name="pixel_format" value="rgba"/><rfilter type="box"/>
        </film>
    </sensor>""" for v in views)
    return f"""<scene version="3.0.0">
    <default name="envmap" value="env.exr"/>
    <integrator type="path">
        <integer name="max_depth" value="2"/><boolean name="hide_emitters" value="true"/>
    </integrator>{sensors}
    <emitter type="envmap"><string name="filename" value="$envmap"/></emitter>{extra}
    <shape type="sphere">
        <bsdf type="diffuse"><rgb name="reflectance" value="0.8, 0.7, 0.6"/></bsdf>
    </shape>
</scene>
"""


def analytic_sky(height: int = 32) -> np.ndarray:
    """A smooth coloured sky, a polynomial of degree 2 in the direction (bands l <= 2 only),
    positive everywhere (its terms' magnitudes sum to 0.92 < 1)."""
    d = latlong_directions(2 * height, height)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    f = 1 + 0.35 * y + 0.2 * x - 0.15 * z + 0.12 * (x * x - z * z) + 0.1 * x * y
    return (f[..., None] * np.array([1.0, 0.9, 0.7])).astype(np.float32)


def make_views(folder, views, spp: int = 64, seed: int = 1000, size: int = SIZE, extra: str = "",
               env=None):
    """The scene file, the sky EXR (``env``, default :func:`analytic_sky`) and one render per
    sensor (seeds seed, seed+1, ...)."""
    os.makedirs(folder, exist_ok=True)
    scene = os.path.join(folder, "scene.xml")
    with open(scene, "w", encoding="utf-8") as f:
        f.write(scene_xml(views, size, extra))
    sky = os.path.join(folder, "sky.exr")
    shbake.write_exr(sky, analytic_sky() if env is None else env)
    mi = backend.mitsuba()
    sc = load_file(scene, envmap=sky)
    paths = []
    for i in range(len(views)):
        img = np.array(mi.render(sc, sensor=i, spp=spp, seed=seed + i), dtype=np.float32)
        paths.append(os.path.join(folder, f"view{i}.exr"))
        shbake.write_exr(paths[-1], img[..., :3])
    return scene, sky, paths


@pytest.fixture(scope="module")
def six(tmp_path_factory):
    scene, sky, paths = make_views(str(tmp_path_factory.mktemp("six")), list(VIEWS), spp=128)
    result = shbake.fit(scene, paths, l_max=2, passes=4, seed=0)  # the default basis spp
    return result, shbake.bake(sky, l_max=2)


@pytest.fixture(scope="module")
def one(tmp_path_factory):
    scene, sky, paths = make_views(str(tmp_path_factory.mktemp("one")), ["+z"])
    return scene, sky, paths


def test_fit_matches_the_exact_bake_of_the_map(six):
    """Six views: every irradiance coefficient within 1% of |E00| of the exact bake.  The 1% is
    over 3σ: the fit's own standard errors are at most 0.3% of |E00| (0.05% measured over
    three sets of seeds with the default batched basis, where the largest error was
    0.08-0.12%)."""
    result, ref = six
    e00 = np.abs(ref.irradiance[0])
    se = result.sh.std_error * a_hat_per_index(2)[:, None]
    assert (se.max(axis=0) <= 0.003 * e00).all(), se.max(axis=0) / e00
    err = np.abs(result.sh.irradiance - ref.irradiance)
    assert (err.max(axis=0) <= 0.01 * e00).all(), err.max(axis=0) / e00


def test_covariance_is_consistent_with_the_errors(six):
    """The errors are those of the reported covariance (green; the grey sky makes the channels
    nearly equal): the 9 z-scores have no |z| over 4 and at most one over 3, and the
    Mahalanobis distance eᵀC⁻¹e, χ²_9 for errors of covariance C (the coefficients are
    correlated, so Σz² is not), lies within χ²_9's 0.1%..99.9% quantiles (measured 14.5, 6.4,
    8.6 over three sets of seeds)."""
    result, ref = six
    e = result.sh.radiance[:, 1] - ref.radiance[:, 1]
    z = e / np.sqrt(result.covariance[1].diagonal())
    assert np.abs(z).max() < 4 and (np.abs(z) > 3).sum() <= 1, z
    d2 = float(e @ np.linalg.solve(result.covariance[1], e))
    assert CHI2_9[0] <= d2 <= CHI2_9[1], (d2, z)
    assert result.covariance.shape == (3, 9, 9)
    assert np.allclose(result.covariance, np.swapaxes(result.covariance, 1, 2))
    assert np.allclose(result.sh.std_error[:, 0], np.sqrt(result.covariance[0].diagonal()))


def test_six_views_constrain_every_coefficient(six):
    """Seen from every side, the smallest singular value is the transfer's own Â_2/Â_0 = 1/4
    (within the pixels' uneven spread over the normals, ±20%), and nothing is unconstrained."""
    result, _ = six
    assert result.unconstrained == ()
    assert 0.2 <= min(result.singular_values) <= 0.3, result.singular_values
    # each image's residual is the images' noise: 128 spp of a smooth sky on a diffuse sphere
    # leaves a few % per pixel; a wrong model would leave tens of %
    assert all(0 < r < 0.1 for r in result.residual), result.residual
    # every pixel some basis render reaches: the 780 the sphere covers, less an edge pixel
    # that no basis sample happened to hit
    assert all(775 <= k <= 780 for k in result.pixels), result.pixels


def test_one_side_names_the_unconstrained_coefficients(one):
    """Seen from +z only, the normals facing away are never seen: the weakest direction mixes
    L00, L1,0 and L2,0 (the coefficients along the view axis, z): 0.011 of the largest in the
    noiseless design (the SVD of Â_l Y_k at the normals this camera's pixels see, computed
    analytically; the next two are 0.04), 20x below what six views give.  The fit estimates it
    without the basis noise's bias (fitlsq.corrected_gram): measured 0.000-0.012 over three sets
    of seeds; the biased estimate read 0.08 from a 16-spp basis."""
    scene, _, paths = one
    result = shbake.fit(scene, paths, l_max=2, spp=64, passes=4, seed=0)
    assert result.unconstrained, result.singular_values
    weakest = min(result.unconstrained, key=lambda u: u.relative_singular_value)
    assert weakest.relative_singular_value < 0.06
    assert {(1, 0), (2, 0)} <= set(weakest.coefficients), weakest
    assert math.isclose(np.linalg.norm(weakest.direction), 1.0, rel_tol=1e-9)


def test_mask_narrows_the_pixels_fitted(one):
    """mask= keeps only its pixels (the left half of the one view: 390 of the 780)."""
    scene, _, paths = one
    keep = np.zeros((SIZE, SIZE), bool)
    keep[:, :SIZE // 2] = True
    result = shbake.fit(scene, paths, l_max=1, spp=8, passes=2, mask=[keep])
    assert result.pixels[0] <= 390 and result.pixels[0] >= 380, result.pixels
    with pytest.raises(shbake.InputError, match=r"mask\[0\]: shape \(4, 4\)"):
        shbake.fit(scene, paths, l_max=1, spp=8, passes=2, mask=[np.ones((4, 4), bool)])


def test_the_command_line_writes_an_ordinary_coefficient_file(one, tmp_path):
    scene, _, paths = one
    out = tmp_path / "fit.json"
    r = run_cli("fit", scene, "--image", paths[0], "--lmax", "2", "-o", out, "--spp", "64")
    assert r.returncode == 0, r.stderr
    assert "unconstrained" in r.stderr and "residual" in r.stderr, r.stderr
    sh = shbake.read_json(out)  # a reader of coefficient files reads it
    assert sh.l_max == 2 and sh.std_error is not None
    data = json.loads(out.read_text())
    assert np.asarray(data["fit"]["covariance"]).shape == (3, 9, 9)
    assert len(data["fit"]["singular_values"]) == 9 and data["fit"]["unconstrained"]
    r = run_cli("export", out, "--to", "threejs", "-o", tmp_path / "probe.json")
    assert r.returncode == 0, r.stderr


def test_regularize_pulls_toward_the_prior(one, tmp_path):
    """A strong λ pulls the one-sided fit onto its prior: a flat sky (only L00 left, and L00
    the data's: its standard error stays that of a fit of L00 alone, l_max 0, within 10%, not
    0), or a given coefficient file (the exact bake, reproduced)."""
    scene, sky, paths = one
    flat = shbake.fit(scene, paths, l_max=2, spp=8, passes=2, regularize=1e6)
    assert np.abs(flat.sh.radiance[1:]).max() < 1e-4 * np.abs(flat.sh.radiance[0]).max()
    assert flat.prior.startswith("flat sky")
    alone = shbake.fit(scene, paths, l_max=0, spp=8, passes=2)
    assert np.allclose(flat.sh.std_error[0], alone.sh.std_error[0], rtol=0.1), (
        flat.sh.std_error[0], alone.sh.std_error[0])
    assert np.allclose(flat.sh.radiance[0], alone.sh.radiance[0], rtol=0.01)
    ref = shbake.bake(sky, l_max=2)
    shbake.write_json(ref, tmp_path / "prior.json")
    pulled = shbake.fit(scene, paths, l_max=2, spp=8, passes=2, regularize=1e6,
                        prior=tmp_path / "prior.json")
    assert np.allclose(pulled.sh.radiance, ref.radiance, atol=1e-4 * ref.radiance[0].max())
    assert pulled.prior == str(tmp_path / "prior.json")
    with pytest.raises(shbake.UsageError, match="prior= is used only with regularize= > 0"):
        shbake.fit(scene, paths, prior=tmp_path / "prior.json")


def test_the_scene_s_own_emitters_are_subtracted(tmp_path):
    """A point light beside the sphere adds F of eq. (1), rendered with a black environment:
    the fitted environment is still the exact bake's, each coefficient within 4 of its reported
    standard errors (two opposite views: nothing is unconstrained)."""
    lamp = """
    <emitter type="point"><point name="position" x="1.5" y="1.5" z="2"/>
        <rgb name="intensity" value="8"/></emitter>"""
    scene, sky, paths = make_views(str(tmp_path), ["+z", "-z"], spp=128, extra=lamp)
    result = shbake.fit(scene, paths, l_max=2, spp=128, passes=4, seed=5)
    ref = shbake.bake(sky, l_max=2)
    z = (result.sh.radiance - ref.radiance) / result.sh.std_error
    assert np.abs(z).max() < 4, z
    # the lamp's steep gradient across each pixel, sampled at random sub-pixel positions, adds
    # to the noise of the view it lights (0.11 against 0.03): still the noise, not tens of %
    assert result.unconstrained == () and max(result.residual) < 0.2, result.residual


@pytest.mark.parametrize("case", ["wrong-size", "fewer-images", "missing-file", "no-envmap"])
def test_bad_input_is_one_line_and_exit_2(one, tmp_path, case):
    scene, _, paths = one
    two = tmp_path / "two.xml"
    two.write_text(scene_xml(["+z", "+x"]), encoding="utf-8")
    const = tmp_path / "const.xml"
    const.write_text(scene_xml(["+z"]).replace(
        '<emitter type="envmap"><string name="filename" value="$envmap"/></emitter>',
        '<emitter type="constant"/><texture type="bitmap" id="t"><string name="filename" '
        'value="$envmap"/></texture>'), encoding="utf-8")
    small = tmp_path / "small.exr"
    shbake.write_exr(small, np.ones((16, 16, 3), np.float32))
    args, said = {
        "wrong-size": ((scene, "--image", small), f"{small}: 16x16 is not the size of the "
                                                  f"scene's sensor 0 (32x32)"),
        "fewer-images": ((two, "--image", paths[0]), "the scene has 2 sensor(s) and --image "
                                                     "has 1"),
        "missing-file": ((scene, "--image", tmp_path / "nope.exr"), "nope.exr: no such file"),
        "no-envmap": ((const, "--image", paths[0]),
                      f"{const}: the scene has a ConstantBackgroundEmitter environment"),
    }[case]
    out = tmp_path / "fit.json"
    r = run_cli("fit", *args, "-o", out)
    assert r.returncode == 2 and said in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not out.exists()


def test_the_batched_and_the_maps_basis_give_the_same_fit(tmp_path):
    """The two ways of rendering the basis (fit's module docstring) on the same images: the
    batched basis (one render per pass, Y_k evaluated where each path leaves) and the signed
    envmaps through Mitsuba's own path integrator agree per coefficient within
    4·sqrt(se_batched² + se_maps²) (they share the images, so the bound overstates their
    difference's spread); both are within 4 of their own standard errors of the exact bake."""
    scene, sky, paths = make_views(str(tmp_path), ["+z", "-z"], spp=64, seed=3000)
    ref = shbake.bake(sky, l_max=2)
    batched = shbake.fit(scene, paths, l_max=2, spp=64, passes=4, seed=1, basis="batched")
    maps = shbake.fit(scene, paths, l_max=2, spp=64, passes=4, seed=1, basis="maps")
    bound = 4 * np.sqrt(batched.sh.std_error ** 2 + maps.sh.std_error ** 2)
    diff = np.abs(batched.sh.radiance - maps.sh.radiance)
    assert (diff <= bound).all(), (diff / bound).max()
    for r in (batched, maps):
        assert (np.abs(r.sh.radiance - ref.radiance) < 4 * r.sh.std_error).all()
    with pytest.raises(shbake.UsageError, match="basis='pixels' must be one of"):
        shbake.fit(scene, paths, basis="pixels")


def test_a_scene_whose_integrator_is_not_path_falls_back_to_the_maps(tmp_path):
    """basis="auto" with Mitsuba's `direct` integrator renders the signed envmaps through it
    (the batched basis traces the path integrator only) and still finds the exact bake within
    4 standard errors (direct = path at max_depth 2 for this convex sphere); basis="batched"
    is refused in one line naming the scene and its integrator."""
    scene, sky, paths = make_views(str(tmp_path), ["+z", "-z"], spp=64, seed=3100)
    text = open(scene, encoding="utf-8").read()
    direct = tmp_path / "direct.xml"
    direct.write_text(text.replace('<integrator type="path">', '<integrator type="direct">')
                      .replace('<integer name="max_depth" value="2"/>', ""), encoding="utf-8")
    ref = shbake.bake(sky, l_max=2)
    r = shbake.fit(direct, paths, l_max=2, spp=32, passes=4, seed=2)
    assert (np.abs(r.sh.radiance - ref.radiance) < 4 * r.sh.std_error).all()
    with pytest.raises(shbake.InputError, match=r"direct\.xml: the scene's integrator is "
                                                r"DirectIntegrator; basis='batched'"):
        shbake.fit(direct, paths, basis="batched")


def test_a_mask_bsdf_takes_the_maps_basis(tmp_path):
    """A half-opaque `mask` BSDF has a null component, which the batched basis does not trace
    as Mitsuba does: basis="auto" renders the signed envmaps instead (and finds the exact bake
    within 4 standard errors), basis="batched" is refused naming the BSDF."""
    masked = scene_xml(["+z", "-z"]).replace(
        '<bsdf type="diffuse"><rgb name="reflectance" value="0.8, 0.7, 0.6"/></bsdf>',
        '<bsdf type="mask"><float name="opacity" value="0.5"/><bsdf type="diffuse">'
        '<rgb name="reflectance" value="0.8, 0.7, 0.6"/></bsdf></bsdf>')
    scene, sky, paths = make_views(str(tmp_path), ["+z", "-z"], spp=64, seed=3200)
    with open(scene, "w", encoding="utf-8") as f:
        f.write(masked)
    mi = backend.mitsuba()
    sc = load_file(scene, envmap=sky)
    for i, p in enumerate(paths):
        shbake.write_exr(p, np.array(mi.render(sc, sensor=i, spp=64, seed=3200 + i),
                                     dtype=np.float32)[..., :3])
    ref = shbake.bake(sky, l_max=2)
    r = shbake.fit(scene, paths, l_max=2, spp=32, passes=4, seed=3)
    assert (np.abs(r.sh.radiance - ref.radiance) < 4 * r.sh.std_error).all()
    with pytest.raises(shbake.InputError, match="the scene has a MaskBSDF, whose null component"):
        shbake.fit(scene, paths, basis="batched")


@pytest.mark.parametrize("case", ["spp-over-2^32", "aov-integrator", "no-integrator", "crop",
                                  "regularize-huge", "nan-prior", "images-none", "scene-none",
                                  "scene-bytes", "prior-number", "string-array",
                                  "complex-array", "maps-default-spp"])
def test_hostile_settings_are_refused_by_kind(one, tmp_path, case):
    """Each is a UsageError or InputError naming what is wrong, before any basis render
    (before: a Mitsuba RuntimeError, a numpy error, a NaN result or a raw TypeError)."""
    scene, _, paths = one
    text = open(scene, encoding="utf-8").read()

    def variant(old, new):
        path = tmp_path / f"{abs(hash((old, new)))}.xml"
        path.write_text(text.replace(old, new), encoding="utf-8")
        return path

    nan_prior = shbake.SH(radiance=np.full((9, 3), np.nan))
    call, kind, said = {
        "spp-over-2^32": (dict(spp=2 ** 31, passes=2), shbake.UsageError, "over the 2^32"),
        "aov-integrator": (dict(scene=variant(
            '<integrator type="path">\n        <integer name="max_depth" value="2"/>'
            '<boolean name="hide_emitters" value="true"/>\n    </integrator>',
            '<integrator type="aov"><string name="aovs" value="dd:depth"/></integrator>'),
            spp=8, passes=2), shbake.InputError, "not RGB or RGBA"),
        "no-integrator": (dict(scene=variant(
            '<integrator type="path">\n        <integer name="max_depth" value="2"/>'
            '<boolean name="hide_emitters" value="true"/>\n    </integrator>', ""), spp=8,
            passes=2), shbake.InputError, "has no <integrator>"),
        "crop": (dict(scene=variant('<string name="pixel_format" value="rgba"/>',
                                    '<string name="pixel_format" value="rgba"/><integer '
                                    'name="crop_width" value="8"/><integer name="crop_height" '
                                    'value="8"/>'), spp=8, passes=2),
                 shbake.InputError, "has a crop window"),
        "regularize-huge": (dict(regularize=1e308), shbake.UsageError, "regularize=1e+308"),
        "nan-prior": (dict(regularize=1.0, prior=nan_prior, spp=8, passes=2), shbake.InputError,
                      "non-finite"),
        "images-none": (dict(images=None), shbake.UsageError, "images=None must be"),
        "scene-none": (dict(scene=None), shbake.UsageError, "scene=None must be"),
        "scene-bytes": (dict(scene=os.fsencode(scene)), shbake.UsageError, "must be the path"),
        "prior-number": (dict(regularize=1.0, prior=42), shbake.UsageError, "prior=42 must be"),
        "string-array": (dict(images=[np.full((32, 32, 3), "x")]), shbake.InputError,
                         "must hold real numbers"),
        "complex-array": (dict(images=[np.ones((32, 32, 3), complex)]), shbake.InputError,
                          "must hold real numbers"),
        "maps-default-spp": (dict(basis="maps", passes=3), shbake.UsageError,
                             "spp=64 must be a multiple of passes=3"),
    }[case]
    kwargs = {"scene": scene, "images": paths, "l_max": 2, **call}
    with pytest.raises(kind, match=re.escape(said)):
        shbake.fit(kwargs.pop("scene"), kwargs.pop("images"), **kwargs)


def test_the_output_follows_the_one_rule(one, tmp_path):
    """-o as every command takes it: a folder (existing, or named with a trailing /) receives
    <scene stem>.json; a text file under an image's extension is refused before any render."""
    scene, _, paths = one
    base = ("fit", scene, "--image", paths[0], "--lmax", "0", "--spp", "4", "--passes", "2")
    (tmp_path / "there").mkdir()
    for o, made in ((tmp_path / "there", tmp_path / "there" / "scene.json"),
                    (f"{tmp_path / 'new'}/", tmp_path / "new" / "scene.json")):
        r = run_cli(*base, "-o", o)
        assert r.returncode == 0 and made.is_file(), r.stderr
    r = run_cli(*base, "-o", tmp_path / "fit.exr")
    assert r.returncode == 2 and "-o ends in .exr, but the file is text (.json)" in r.stderr
    assert not (tmp_path / "fit.exr").exists()


def test_a_preview_png_a_soft_filter_and_an_abbreviated_flag(one, tmp_path):
    """A PNG shbake wrote as a preview (tone-mapped) is refused as a photo; a film with a
    Gaussian filter is fitted with a warning that its standard errors come out too small
    (neighbouring pixels share samples); an abbreviated flag is not taken for the long one."""
    scene, _, paths = one
    preview = tmp_path / "view.png"
    shbake.write_image(preview, shbake.read_image(paths[0]).pixels)
    with pytest.raises(shbake.InputError, match="a preview shbake wrote"):
        shbake.fit(scene, [preview], l_max=0, spp=4, passes=2)
    soft = tmp_path / "soft.xml"
    soft.write_text(open(scene, encoding="utf-8").read().replace(
        '<rfilter type="box"/>', '<rfilter type="gaussian"/>'), encoding="utf-8")
    with pytest.warns(UserWarning, match="GaussianFilter, which spreads each sample"):
        shbake.fit(soft, paths, l_max=0, spp=4, passes=2)
    r = run_cli("fit", scene, "--image", paths[0], "--light", "1", "-o", tmp_path / "x.json")
    assert r.returncode == 2 and "unrecognized arguments: --light 1" in r.stderr, r.stderr


def test_an_area_light_in_view_under_hide_emitters_takes_the_maps(tmp_path):
    """A small area light between the camera and the sphere, under hide_emitters: Mitsuba
    3.9.1's pixels behind it are not what the batched basis traces (measured: 0.57 darker of
    0.8 under a constant sky, where the batch passes the camera ray through), so
    basis="auto" renders the signed envmaps through Mitsuba's own integrator and finds the
    exact bake within 4 standard errors; basis="batched" is refused in one line (before that
    refusal, the batch was 6-9 standard errors off here)."""
    lamp = """
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.2"/><translate x="0.5" z="2.2"/>
        </transform>
        <emitter type="area"><rgb name="radiance" value="20"/></emitter>
    </shape>"""
    scene, sky, paths = make_views(str(tmp_path), ["+z", "-z"], spp=128, seed=3300, extra=lamp)
    ref = shbake.bake(sky, l_max=2)
    r = shbake.fit(scene, paths, l_max=2, spp=64, passes=4, seed=4)
    assert (np.abs(r.sh.radiance - ref.radiance) < 4 * r.sh.std_error).all(), (
        (r.sh.radiance - ref.radiance) / r.sh.std_error)
    with pytest.raises(shbake.InputError, match="an area emitter under hide_emitters"):
        shbake.fit(scene, paths, basis="batched")

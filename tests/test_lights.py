"""Dominant lights (shbake.lights, issue 17): exact removal, only where it helps, and the figures
the README quotes, each against brute-force cosine integration of the map itself (the midpoint
rule over Mitsuba's bilinear interpolant, independent of the projection and of the lights code).
"""

import json
import math

import numpy as np
import pytest

import shbake
from shbake import lights as lt
from shbake.conventions import latlong_directions
from shbake.project import project_latlong_reference
from shbake.diagnostics import fibonacci_sphere
from tests.helpers import brute_force_irradiance, interior, run_cli, sunny

LUM = np.array([0.2126, 0.7152, 0.0722])


@pytest.fixture(scope="module")
def default_sky_env():
    return shbake.load(None)


def rel_rmse(e, ref):
    """RMS over the sphere of the luminance error, relative to mean E (as the diagnostics)."""
    a, b = e @ LUM, ref @ LUM
    return math.sqrt(np.mean((a - b) ** 2)) / b.mean()


def smooth(height=64):
    """A positive map with content up to band 4 and no compact light."""
    d = latlong_directions(2 * height, height)
    x, y, z = np.moveaxis(d, -1, 0)
    v = 1.0 + 0.4 * y + 0.2 * x * z + 0.15 * (x ** 2 - z ** 2) * y + 0.1 * x * y * (7 * z ** 2 - 1)
    return np.ascontiguousarray(v[..., None] * np.array([0.9, 1.0, 1.1]), np.float32)


def test_light_plus_residual_is_the_map():
    """Point 1: the residual's projection plus the lights' equals the plain projection, both by
    the float64 reference rule (tolerance 1e-9 of L00: the float64 rounding of sums of 32768
    terms is ~1e-12); the residual never exceeds the map; E⊥ is ∫ ΔL dω = 2√π × ΔL's L00."""
    img, s = sunny()
    env = shbake.load(img)
    high = project_latlong_reference(img, 8)
    found = lt.extract(env, high, 2, 1)
    assert len(found.lights) == 1
    res = found.residual.image
    assert res.dtype == np.float32 and np.all(res <= img) and np.all(res >= 0)
    taken = img.astype(np.float64) - res
    scale = abs(high[0]).max()
    plain, parts = high, project_latlong_reference(res, 8) + project_latlong_reference(taken, 8)
    assert np.abs(parts - plain).max() < 1e-9 * scale
    # the extraction's own coefficients of the light come from the fast rule (float32 texel
    # sums, pinned to the reference at 1e-4 |L00| in test_project; measured 1e-7 here)
    assert np.abs(found.light_coeffs - project_latlong_reference(taken, 8)).max() < 1e-6 * scale
    light = found.lights[0]
    assert np.allclose(light.irradiance, 2 * math.sqrt(math.pi) * found.light_coeffs[0], rtol=1e-12)
    # the sun's direction, from its first moment: within a texel pitch (1.4°) of the lobe's axis
    assert math.degrees(math.acos(min(1.0, light.direction @ s))) < 1.4
    assert light.texels == np.count_nonzero(taken.any(axis=-1))
    # the sun carries ∫ 3000 e^{(cos-1)/σ²} dω ≈ 3000·2πσ² = 7.54 (green 0.92 of it): within the
    # few % of sky under the cap that the fill does not remove exactly
    assert light.irradiance[0] == pytest.approx(2 * math.pi * 0.02 ** 2 * 3000, rel=0.05)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["sunny", "default"])
def test_sun_figures_against_brute_force(case, default_sky_env):
    """Point 3: at l_max 2, SH + the light against brute-force E over 1500 normals is ≤ 0.4×
    the plain SH's error, and E ≥ 0 everywhere without any window (measured: sunny 0.021×,
    default sky 0.039×; the README's table).  The bake's predicted figures come from bands ≤ 8
    (Parseval): without the light they agree with brute force within 15 % (measured 2 %); with
    it they are a lower bound, since a directional light's only error beyond the SH part is
    the sharp kink of E⊥ max(0, n·s) at grazing where the true cap rounds it off, which lives
    in bands > 8 (measured: default sky 0.36 % predicted vs 0.37 %, the 1.2° sun 0.09 % vs
    0.22 %; a brute force of 1024 or 1536 rows changes the latter by < 5 %)."""
    img = sunny()[0] if case == "sunny" else default_sky_env.image
    n = fibonacci_sphere(1500)
    ref = brute_force_irradiance(img, n)
    plain = shbake.bake(img, l_max=2)
    sun = shbake.bake(img, l_max=2, lights=1)
    assert len(sun.lights) == 1
    a, b = rel_rmse(plain.irradiance_at(n), ref), rel_rmse(sun.irradiance_at(n), ref)
    print(f"{case}: plain {a:.4f}, with the light {b:.4f} ({b / a:.3f}x)")
    assert b <= 0.4 * a
    assert (plain.irradiance_at(n) < 0).any() or case == "sunny"
    assert (sun.irradiance_at(n) >= 0).all()
    assert sun.diagnostics.min_irradiance is not None and min(sun.diagnostics.min_irradiance) >= 0
    pred = sun.diagnostics.truncation_rel_rmse
    without = sun.diagnostics.without_lights.truncation_rel_rmse
    assert without == pytest.approx(a, rel=0.15)
    assert pred <= 1.15 * b and pred >= (0.85 * b if case == "default" else 0.3 * b)


@pytest.mark.slow  # brute-force reference: 1500 normals × 384×768 nodes
def test_interior_keeps_lamps_and_is_never_worse():
    """Point 3: a room lit by four lamps: auto keeps more than one, and SH + lights is never
    worse than plain by brute force (measured: 4 lights, 3.24 % → 0.43 %, 0.13×); asking for
    one light is never worse either (2.51 %), and E ≥ 0 with either."""
    img = interior()
    n = fibonacci_sphere(1500)
    ref = brute_force_irradiance(img, n, n_theta=384)
    plain = rel_rmse(shbake.bake(img, l_max=2).irradiance_at(n), ref)
    auto = shbake.bake(img, l_max=2, lights="auto")
    one = shbake.bake(img, l_max=2, lights=1)
    assert len(auto.lights) >= 2
    ea, e1 = rel_rmse(auto.irradiance_at(n), ref), rel_rmse(one.irradiance_at(n), ref)
    print(f"interior: plain {plain:.4f}, 1 light {e1:.4f}, auto ({len(auto.lights)}) {ea:.4f}")
    assert e1 <= plain and ea <= e1
    assert (auto.irradiance_at(n) >= 0).all() and (one.irradiance_at(n) >= 0).all()
    assert auto.diagnostics.lights.kept == len(auto.lights)
    # brightest first: E⊥ falls (luminance) in the order they were taken
    lum = [float(li.irradiance @ LUM) for li in auto.lights]
    assert lum[0] == max(lum)


def test_smooth_map_extracts_nothing():
    """Point 2: a map with no compact light (bands ≤ 4 only) keeps no light under auto, and the
    coefficients are then the plain bake's, bit for bit."""
    img = smooth()
    plain = shbake.bake(img, l_max=2)
    auto = shbake.bake(img, l_max=2, lights="auto")
    assert auto.lights == () and auto.diagnostics.lights.kept == 0
    assert auto.diagnostics.lights.tried >= 1
    assert np.array_equal(auto.radiance, plain.radiance)


def test_rotation_carries_the_lights():
    """Rotating SH + lights equals baking the rotated map's model: E(R n) of the rotated result
    is E(n) of the original (equivariance, to float64 rounding)."""
    img, _ = sunny(64)
    sh = shbake.bake(img, l_max=2, lights=1)
    m = shbake.axis_angle([0.3, 1.0, -0.2], 40.0)
    rot = sh.rotated(m)
    n = fibonacci_sphere(200)
    assert np.allclose(rot.irradiance_at(n @ np.asarray(m).T), sh.irradiance_at(n), rtol=1e-9, atol=1e-12)
    assert np.allclose(rot.lights[0].direction, np.asarray(m) @ sh.lights[0].direction)


def test_json_round_trip_and_bad_rows(tmp_path):
    """The JSON carries the lights bit-exactly; a malformed row is refused with the file named."""
    img, _ = sunny(64)
    sh = shbake.bake(img, l_max=2, lights=1)
    path = tmp_path / "s.json"
    shbake.write_json(sh, path)
    back = shbake.read_json(path)
    assert len(back.lights) == 1
    for a, b in zip(sh.lights, back.lights):
        assert np.array_equal(a.direction, b.direction) and np.array_equal(a.irradiance, b.irradiance)
        assert (a.solid_angle, a.texels) == (b.solid_angle, b.texels)
    doc = json.loads(path.read_text())
    for bad in ({"direction": [0, 0, 0], "irradiance": [1, 1, 1]},
                {"direction": [0, 1, 0], "irradiance": [1, 1]},
                {"direction": [0, 1, 0], "irradiance": [1, float("nan"), 1]},
                {"direction": [0, 1, 0], "irradiance": [-1, 1, 1]},
                "sun"):
        doc["lights"] = [bad]
        p = tmp_path / "bad.json"
        p.write_text(json.dumps(doc))
        with pytest.raises(shbake.InputError, match="bad.json"):
            shbake.read_json(p)


def test_cli_sun_lights_and_bad_values(tmp_path):
    img, _ = sunny(64)
    src = tmp_path / "sun.exr"
    shbake.write_exr(src, img)
    out = tmp_path / "s.json"
    r = run_cli("bake", src, "--sun", "-o", out)
    assert r.returncode == 0, r.stderr
    assert "1 directional light" in r.stdout + r.stderr
    doc = json.loads(out.read_text())
    assert len(doc["lights"]) == 1 and "lights" in doc["units"]
    info = run_cli("info", out)
    assert info.returncode == 0 and "light 0: direction" in info.stdout and "without the lights" in info.stdout
    for bad in (["--lights", "9"], ["--lights", "-1"], ["--lights", "many"], ["--lights", "2", "--sun"]):
        dest = tmp_path / "bad.json"
        r = run_cli("bake", src, *bad, "-o", dest)
        assert r.returncode == 2, (bad, r.stderr)
        assert not dest.exists()
        assert len(r.stderr.strip().splitlines()) == 1 or "usage" in r.stderr
    assert "--lights" in run_cli("bake", src, "--lights", "9", "-o", tmp_path / "x.json").stderr
    # a batch: each map keeps what helps it (the smooth one none), the table says how many
    flat = tmp_path / "smooth.exr"
    shbake.write_exr(flat, smooth(32))
    r = run_cli("bake", src, flat, "--lights", "auto", "-o", f"{tmp_path}/lib/")
    assert r.returncode == 0, r.stderr
    table = (r.stdout + r.stderr).splitlines()
    assert "lights" in table[0].split()
    kept = {line.split()[0].rsplit("/", 1)[-1]: int(line.split()[-2]) for line in table[1:3]}
    assert kept == {"sun.exr": 1, "smooth.exr": 0}
    doc = json.loads((tmp_path / "lib" / "smooth.json").read_text())
    assert "lights" not in doc and doc["diagnostics"]["lights"]["kept"] == 0


def test_api_bad_count():
    for bad in (9, -1, "some", 1.5, True):
        with pytest.raises(shbake.UsageError, match="lights"):
            shbake.bake(np.ones((8, 16, 3), np.float32), lights=bad)


@pytest.mark.parametrize("layout,size", [("faces", 64), ("angular", 192)])
def test_lights_in_cube_and_angular_maps(layout, size):
    """Every layout gives its texels' directions and solid angles (summing to 4π: exactly for
    cube faces; for the angular map as its projection integrates the pixels, which leaves out
    those whose centre is outside the circle, 9.1e-6 short at 192²), so the sun
    comes out of a cube map or an angular map of the same sky as out of the lat-long one:
    direction within 0.1° (measured 0.03°), E⊥ within 3 % (measured 1.1 % and 0.8 %: the
    resampling's smoothing moves a little of the sun into the ring), and the split is exact in
    the layout's own projection."""
    img, _ = sunny(96)
    ref = shbake.bake(img, lights=1).lights[0]
    data = shbake.resample(shbake.load(img), layout, size)
    env = shbake.load(data, layout="auto" if layout == "faces" else layout)
    _, omega = env.texels()
    assert omega.sum() == pytest.approx(4 * math.pi, rel=1e-5)
    light = shbake.bake(data, layout="auto" if layout == "faces" else layout, lights=1).lights[0]
    assert math.degrees(math.acos(min(1.0, light.direction @ ref.direction))) < 0.1
    assert np.allclose(light.irradiance, ref.irradiance, rtol=0.03)
    high = env.project(8)
    found = lt.extract(env, high, 2, 1)
    assert np.abs(found.light_coeffs + found.residual.project(8) - high).max() < 1e-9 * abs(high[0]).max()

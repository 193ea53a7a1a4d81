"""shbake.fit with a directional light (``lights=1``) and a sphere resting on a plane, against
independent references: the sun's known direction and E⊥ in the test map (analytic: the lobe
3000·exp((d·s - 1)/σ²), σ = 0.02, integrates to 3000·2πσ²(1 - e^(-2/σ²)) per unit colour) and
shbake's exact bake of the map that lit the renders.

Renders: Mitsuba, fixed seeds, 32x32, at most 6 views, at most 64 spp.
"""

import math

import numpy as np
import pytest

import shbake
from tests.helpers import sunny
from tests.test_fit import VIEWS, make_views  # the same sphere, views and renders

#: The sun's colour in tests.helpers.sunny, and its E⊥ per unit colour (module docstring).
SUN_RGB = np.array([1.0, 0.92, 0.8])
SUN_E = 3000.0 * 2 * math.pi * 0.02 ** 2 * (1 - math.exp(-2 / 0.02 ** 2))


@pytest.fixture(scope="module")
def sun(tmp_path_factory):
    env, s = sunny(512)  # 512 rows: the σ = 0.02 sun spans 3 texel pitches, its E⊥ is exact
    scene, sky, paths = make_views(str(tmp_path_factory.mktemp("sun")), list(VIEWS), env=env)
    return scene, sky, paths, s


@pytest.mark.parametrize("l_max", [1, 2])
def test_the_sun_is_fitted_beside_the_sh(sun, tmp_path, l_max):
    """Six views of a diffuse sphere under tests.helpers.sunny: the fitted light's direction
    within 2° of the sun's, its E⊥ within 5% of the analytic (module docstring) per channel.

    l_max 1: the sky of sunny() is 0.3 + 0.2 y, bands 0-1, so the SH part is exact; the light's
    band 2 (Â_2 = π/4 of Â_0) then identifies E⊥ within 5%: see docs/validation.md for the
    figures over four sets of seeds.  l_max 2: the SH also take band 2, and E⊥ rests on bands
    4+ (Â_4 = π/24) and the terminator, to about 5% (its standard error, which includes the
    direction's): there E⊥ is held within 4 of its standard errors, not to 5%."""
    scene, sky, paths, s = sun
    ref = shbake.bake(sky, l_max=l_max, lights=1)  # shbake's own extraction, against analytic
    assert np.allclose(ref.lights[0].irradiance, SUN_E * SUN_RGB, rtol=0.005)
    r = shbake.fit(scene, paths, l_max=l_max, spp=64, passes=4, seed=0, lights=1)
    assert len(r.sh.lights) == 1
    light = r.sh.lights[0]
    angle = math.degrees(math.acos(min(1.0, float(light.direction @ s))))
    assert angle < 2.0, angle
    # the direction's standard error (fit_light's eq. (5), the worse of its two axes): measured
    # 0.085-0.089° at l_max 1 and 0.134-0.138° at l_max 2 over four sets of seeds, where the
    # angle was 0.06-0.20° and 0.11-0.43°: within 4σ plus a systematic 0.10-0.12° along the
    # sun's elevation that 512-spp images show (σ 0.034°), whatever the sun's width (σ 0.015 or
    # 0.02 rad) and the maps' rows (256 or 512 for the fit's lobe, 512 or 1024 for the sun);
    # its source is not found, and it is 1/20 of the 2° asked
    sd = r.light_direction_std_deg[0]
    assert 0.02 < sd < 0.5, sd
    assert angle < 4 * sd + 0.15, (angle, sd)
    rel = light.irradiance / (SUN_E * SUN_RGB) - 1
    se = np.asarray(r.light_std_error[0])
    print(f"l_max {l_max}: angle {angle:.3f} deg (se {r.light_direction_std_deg[0]:.3f}), "
          f"E_perp {rel} (se {se / (SUN_E * SUN_RGB)})")
    if l_max == 1:
        assert np.abs(rel).max() < 0.05, rel
    assert ((se > 0) & (se < (0.01 if l_max == 1 else 0.1) * SUN_E)).all(), se
    assert (np.abs(light.irradiance - SUN_E * SUN_RGB) < 4 * se).all(), (rel, se)
    # E(n) = SH + light against the exact irradiance of the map, over the sphere
    from shbake.conventions import latlong_directions
    from tests.helpers import brute_force_irradiance
    n = latlong_directions(32, 16).reshape(-1, 3)
    exact = brute_force_irradiance(shbake.read_image(sky).pixels, n, n_theta=256)
    rms = np.sqrt(((r.sh.irradiance_at(n) - exact) ** 2).mean(0)) / exact.mean(0)
    assert rms.max() < 0.02, rms  # measured 0.2-0.7% over the three seeds
    # the coefficient file carries it as an ordinary light; an export reads it
    out = tmp_path / "fit.json"
    shbake.fit.write_fit(r, out)
    back = shbake.read_json(out)
    assert np.allclose(back.lights[0].direction, light.direction)
    assert np.allclose(back.lights[0].irradiance, light.irradiance)


@pytest.mark.slow
def test_the_command_line_fits_a_light(sun, tmp_path):
    """--lights 1 reports the light and writes it; --lights 2 is one line, exit 2."""
    from tests.helpers import run_cli

    scene, _, paths, s = sun
    out = tmp_path / "fit.json"
    args = [a for p in paths for a in ("--image", p)]
    r = run_cli("fit", scene, *args, "--lmax", "1", "--spp", "16", "--passes", "2",
                "--lights", "1", "-o", out)
    assert r.returncode == 0, r.stderr
    assert "light: direction" in r.stdout + r.stderr
    assert len(shbake.read_json(out).lights) == 1
    r = run_cli("export", out, "--to", "threejs", "-o", tmp_path / "probe.json")
    assert r.returncode == 0, r.stderr
    r = run_cli("fit", scene, *args, "--lights", "2", "-o", tmp_path / "no.json")
    assert r.returncode == 2 and "--lights 2: must be 0 or 1" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "no.json").exists()


def test_lights_settings_are_refused_before_work(tmp_path):
    with pytest.raises(shbake.UsageError, match=r"lights=2 must be 0 or 1"):
        shbake.fit(tmp_path / "none.xml", [np.zeros((4, 4, 3))], lights=2)
    with pytest.raises(shbake.UsageError, match=r"lights=1 is not fitted with regularize="):
        shbake.fit(tmp_path / "none.xml", [np.zeros((4, 4, 3))], lights=1, regularize=1.0)


#: A diffuse plane (8 x 8, albedo 0.5) at y = -1, under the sphere (radius 1 at the origin).
PLANE = """
    <shape type="rectangle">
        <transform name="to_world"><rotate x="1" angle="-90"/><scale value="4"/>
            <translate y="-1"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.5, 0.5, 0.5"/></bsdf>
    </shape>"""


def degree_two_sky(height: int = 32) -> np.ndarray:
    """tests/test_fit.py's sky: a polynomial of degree 2 (bands l <= 2), positive."""
    from shbake.conventions import latlong_directions

    d = latlong_directions(2 * height, height)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    f = 1 + 0.35 * y + 0.2 * x - 0.15 * z + 0.12 * (x * x - z * z) + 0.1 * x * y
    return (f[..., None] * np.array([1.0, 0.9, 0.7])).astype(np.float32)


@pytest.fixture(scope="module")
def on_plane(tmp_path_factory):
    views = ["+z", "+x", "-z", "-x", "+y"]  # -y would look at the plane's underside
    scene, sky, paths = make_views(str(tmp_path_factory.mktemp("plane")), views, spp=256,
                                   env=degree_two_sky(), extra=PLANE)
    return scene, sky, paths


def _upper_rms(sh, ref, low: float = 0.0) -> np.ndarray:
    from shbake.conventions import latlong_directions

    n = latlong_directions(64, 32).reshape(-1, 3)
    n = n[n[:, 1] > low]
    e, exact = sh.irradiance_at(n), ref.irradiance_at(n)
    return np.sqrt(((e - exact) ** 2).mean(0)) / exact.mean(0)


def test_a_sphere_on_a_plane_names_what_the_plane_hides(on_plane):
    """The plane hides the environment below about 14° under the horizon from everything the
    views see (from the sphere's equator, the plane's edge 4 away is atan(1/4) down).  The
    three weakest directions (relative singular values 0.014-0.05 of the noiseless design,
    against 0.2 with no plane) are unconstrained: the two that tilt the horizon (L1,0 with
    L2,-1; L1,1 with L2,-2) and the nadir (L00 with L1,-1), and each is an irradiance that
    lives below: its RMS over the normals n·y < 0 is more than twice that over n·y > 0.5.

    E(n) over the upper hemisphere (n·y > 0, RMS relative to mean E) is within 2% of the exact
    bake of the map, unregularised (images at 256 spp, the batched basis at 1024): measured
    0.53-0.87% over four sets of seeds (0.13-0.24% over n·y > 0.5).  What is left is noise: the
    hidden nadir's singular value is 0.014, so the images' and the basis's noise there is
    amplified about 70 times, and 64-spp images give 1.2-2.9%.  Before the correction of
    eq. (2') the fit was biased there (L00 20% low and 5.1-5.7% in the upper hemisphere, at any
    basis spp)."""
    from shbake.irradiance import a_hat_per_index
    from shbake.reconstruct import basis_matrix
    from shbake.conventions import latlong_directions

    scene, sky, paths = on_plane
    ref = shbake.bake(sky, l_max=2)
    r = shbake.fit(scene, paths, l_max=2, spp=1024, passes=4, seed=0)
    assert len(r.unconstrained) == 3, r.singular_values
    assert r.noise_limited == (0, 0, 0)
    named = [set(u.coefficients) for u in r.unconstrained]
    for pair in ({(1, 0), (2, -1)}, {(1, 1), (2, -2)}, {(0, 0), (1, -1)}):
        assert any(pair <= set_ for set_ in named), (pair, named)
    n = latlong_directions(64, 32).reshape(-1, 3)
    y = basis_matrix(n, 2) * a_hat_per_index(2)[None]
    for u in r.unconstrained:
        e = y @ np.asarray(u.direction)
        below = np.sqrt((e[n[:, 1] < 0] ** 2).mean())
        above = np.sqrt((e[n[:, 1] > 0.5] ** 2).mean())
        assert below > 2 * above, (u.coefficients, below, above)
    rms = _upper_rms(r.sh, ref)
    print(f"upper-hemisphere E RMS {rms}; n.y > 0.5: {_upper_rms(r.sh, ref, 0.5)}")
    assert rms.max() < 0.02, rms
    # the hidden directions' errors are the reported noise: within 4 standard errors
    z = (r.sh.radiance - ref.radiance) / r.sh.std_error
    assert np.abs(z).max() < 4, z


def test_the_95_percent_intervals_cover(tmp_path):
    """Over 50 seeds of tiny renders (six views, 16x16, images and basis at 16 spp in 4
    passes, the degree-2 sky), the share of the 27 radiance coefficients (9 x RGB) whose error
    against the exact bake is within 1.96 of their reported standard error: nominal 95%, at
    least 90% asked.  The grey sky moves the three channels together, so there are about 450
    independent draws: binomial σ ≈ 1%, and 90% is 5σ below the nominal.  Measured: 93.6%,
    std(z) 1.11, L00's mean z 0.19 (the batched basis).  Before the correction of eq. (2'), by
    weighted least squares over the maps basis, it was 88.9% over 20 seeds, L00's mean z
    -1.44: the basis noise's pull toward 0 (shbake.fit's module docstring).  And the z-scores'
    mean is no bias: |mean z| of L00 within 3 of its σ = 1/√50."""
    ref = None
    covered, z00 = [], []
    for k in range(50):
        scene, sky, paths = make_views(str(tmp_path / f"s{k}"), list(VIEWS), env=degree_two_sky(),
                                       spp=16, seed=1000 + 10 * k, size=16)
        if ref is None:
            ref = shbake.bake(sky, l_max=2)
        r = shbake.fit(scene, paths, l_max=2, spp=16, passes=4, seed=100 * k)
        z = (r.sh.radiance - ref.radiance) / r.sh.std_error
        covered.append(float((np.abs(z) <= 1.96).mean()))
        z00.append(float(z[0].mean()))
    share = float(np.mean(covered))
    print(f"coverage {share:.3f}; L00 mean z {np.mean(z00):.2f}")
    assert share >= 0.90, (share, covered)
    assert abs(np.mean(z00)) < 3 / math.sqrt(50), z00

"""Scene probes and grids against Mitsuba itself.

References: Mitsuba's own cosine-weighted estimate of E(x, n) through the scene's integrator
(no lat-long map, no SH), the exact bake of a map Mitsuba shows as an envmap, and a Mitsuba
render of an object placed in the scene.  Tolerances are in standard errors that the tests
measure (z-scores), plus the truncation and interpolation errors they report."""

import json
import math
import os

import numpy as np
import pytest

import shbake
from shbake.cli import report
from shbake.probes import backface_fractions, bake_grid, bake_probe, load_grid, save_grid
from shbake.render import SCENES, measure_irradiance
from tests.helpers import run_cli, sun_map, write_exr

CBOX = os.path.join(SCENES, "cbox.xml")
NORMALS = np.array([[0, 1, 0], [0, -1, 0], [1, 0, 0], [-1, 0, 0], [0, 0, -1], [0.6, 0.8, 0]])


@pytest.fixture(scope="module")
def probes():
    return {x: bake_probe(CBOX, x, spp=64, l_max=16) for x in [(0.2, 0.3, 0.1), (-0.4, -0.5, 0.3)]}


@pytest.mark.slow
def test_high_order_probe_matches_mitsuba_irradiance(probes):
    """E from an l_max 16 probe equals Mitsuba's cosine-weighted E(x, n) for 6 normals at 2
    points in the Cornell box within 4 combined standard errors (both measured)."""
    for x, p in probes.items():
        e, se = measure_irradiance(CBOX, x, NORMALS, spp=1 << 17)
        z = (p.irradiance_at(NORMALS) - e) / np.hypot(se, p.irradiance_std_error(NORMALS))
        assert np.abs(z).max() < 4.0, (x, z)


def test_low_order_within_its_reported_truncation(probes):
    """The 9-term and l=8 results differ from the truth by their truncation error, which the
    probe reports from its own higher bands (near the small light it is large: up to 14 % at
    l=2 and 6 % at l=8 here, for normals whose horizon cuts the light)."""
    worst = {}
    for x, p in probes.items():
        e, se = measure_irradiance(CBOX, x, NORMALS, spp=1 << 17)
        for l in (2, 8):
            el = p.sh.truncated(l).irradiance_at(NORMALS)
            trunc = np.abs(el - p.irradiance_at(NORMALS))  # reported: bands l+1..16
            assert (np.abs(el - e) <= trunc + 4 * np.hypot(se, p.irradiance_std_error(NORMALS))).all()
            worst[l] = max(worst.get(l, 0), (trunc / e).max())
    assert worst[2] > 0.05 and worst[8] > 0.02  # the figures quoted in the README are real


@pytest.mark.slow
def test_probe_reports_its_truncation(probes, tmp_path):
    """Issue 17, point 5: a probe projects to l_high (8 for l_max 2, 20 for 8, as bake() does)
    and records the truncation error of E with its noise taken out.  Checked against E from the
    l_max 16 probe of the same rays (same seed, so only the order differs) at 1500 normals:
    RMS over the sphere / mean E within 10 % (measured within 1.2 %: the bands 9..16 or 21..16
    the reported figure leaves out, and the 1500-point average); the near-light probe's
    figures are the README's (7.4 % at l_max 2, 0.21 % at 8; the far one 6.0 % and 0.75 %)."""
    from shbake.diagnostics import fibonacci_sphere

    lum = np.array([0.2126, 0.7152, 0.0722])
    n = fibonacci_sphere(1500)
    for x, hi in probes.items():
        e16 = hi.irradiance_at(n) @ lum
        for l_max, l_high in ((2, 8), (8, 20)):
            p = bake_probe(CBOX, x, spp=64, l_max=l_max)
            d = p.sh.diagnostics
            brute = math.sqrt(np.mean((p.irradiance_at(n) @ lum - e16) ** 2)) / e16.mean()
            assert d.l_high == l_high and p.sh.l_max == l_max
            assert d.truncation_rel_rmse == pytest.approx(brute, rel=0.10), (x, l_max)
            assert d.truncation_noise_rel_rmse < 0.1 * d.truncation_rel_rmse
            # the low bands are the same numbers as the l_max 16 probe's (same rays)
            assert np.allclose(p.sh.radiance, hi.sh.radiance[: (l_max + 1) ** 2], rtol=1e-6, atol=1e-9)
    shbake.write_json(p.sh, tmp_path / "p.json")
    r = run_cli("info", tmp_path / "p.json")
    assert r.returncode == 0 and "truncation error of E" in r.stdout and "(bands 9..20)" in r.stdout
    assert "Monte-Carlo noise taken out" in r.stdout


def test_std_error_is_calibrated():
    """The reported std_error equals the actual scatter of the coefficients over 20 seeds.
    (The coefficients are strongly correlated, so two probes alone say little.)  With 19
    degrees of freedom the ratio of the two has a 95 % range of about [0.76, 1.32]; over 9
    coefficients [0.65, 1.45] is allowed.  Measured with 30 seeds: 0.83 to 1.10."""
    ps = [bake_probe(CBOX, (0.1, 0.0, 0.2), spp=16, l_max=2, height=32, seed=s) for s in range(20)]
    rad = np.stack([p.sh.radiance for p in ps])
    reported = np.sqrt(np.mean(np.stack([p.std_error for p in ps]) ** 2, axis=0))
    ratio = rad.std(axis=0, ddof=1) / reported
    assert (0.65 < ratio[:, 1]).all() and (ratio[:, 1] < 1.45).all(), ratio[:, 1]


def test_probe_in_envmap_scene_equals_exact_bake(tmp_path):
    """A probe at the origin of a scene holding only an envmap sees the map itself: its
    coefficients equal the exact bake (same mapping conventions) within capture smoothing
    (< 0.2 % of L00 at height 64, measured 0.05 %) and noise."""
    img = sun_map(32)
    path = write_exr(tmp_path / "sun.exr", {"RGB": img})
    mi = shbake.backend.mitsuba()
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "path"},
                          "emitter": {"type": "envmap", "filename": path}})
    p = bake_probe(scene, (0, 0, 0), spp=16, l_max=4)
    exact = shbake.bake(img, l_max=4)
    ref = exact.radiance
    # The capture's box average + bilinear reconstruction shrinks band l by about l²h²/6,
    # h = π/63 (0.8 % at l = 4): allow that, plus 4 standard errors.
    h = math.pi / 63
    shrink = (shbake.conventions.band_of_index(4) ** 2 * h * h / 6)[:, None] * np.abs(ref)
    assert (np.abs(p.sh.radiance - ref) <= 1.5 * shrink + 4 * p.std_error + 1e-9).all()
    # what probes are for, irradiance, is hardly affected (Â_l weighs the high bands down)
    n = np.random.default_rng(3).normal(size=(100, 3))
    e_ref = exact.irradiance_at(n)
    assert np.abs(p.irradiance_at(n) - e_ref).max() < 2e-3 * e_ref.max()
    # a constant environment is captured exactly (no noise at all)
    const = mi.load_dict({"type": "scene", "integrator": {"type": "path"},
                          "emitter": {"type": "constant", "radiance": {"type": "rgb", "value": 0.5}}})
    c = bake_probe(const, (1, 2, 3), spp=2, batches=2, l_max=2, height=8)
    assert np.allclose(c.sh.radiance[0], 2 * math.sqrt(math.pi) * 0.5, rtol=1e-6)
    assert np.abs(c.sh.radiance[1:]).max() < 1e-6 and np.abs(c.std_error).max() < 1e-6


def test_inside_geometry_flagged():
    scene = os.path.join(SCENES, "cbox_sphere.xml")
    frac = backface_fractions(shbake.backend.mitsuba().load_file(scene),
                              np.array([[0.3, -0.1, 0.2], [0.0, 0.5, 0.0], [0.0, 3.0, 0.0]]))
    assert frac[0] == 1.0 and frac[1] == 0.0  # inside the sphere; in the room
    assert 0.0 < frac[2] < 0.5  # above the ceiling: sees its back, but is not inside anything


@pytest.fixture(scope="module")
def grid():
    return bake_grid(CBOX, (-0.6, -0.6, -0.6, 0.6, 0.6, 0.6), res=(3, 3, 3), spp=16, l_max=4)


def test_grid_save_load_and_interpolation(grid, tmp_path):
    save_grid(grid, tmp_path / "g.npz")
    g = load_grid(tmp_path / "g.npz")
    assert np.array_equal(g.radiance, grid.radiance) and np.array_equal(g.std_error, grid.std_error)
    assert g.bbox == grid.bbox and g.res == (3, 3, 3) and g.l_max == 4 and not g.inside.any()
    pos = grid.positions()
    n = np.tile([[0.0, 1.0, 0.0]], (2, 1))
    # at a node: that probe's E; half way between two nodes: their mean (trilinear)
    node = g.irradiance(pos[1, 2, 0][None], n[:1])[0]
    assert np.allclose(node, g.probe(1, 2, 0).irradiance_at(n[:1])[0], rtol=1e-12)
    mid = g.irradiance(((pos[0, 0, 0] + pos[1, 0, 0]) / 2)[None], n[:1])[0]
    both = (g.probe(0, 0, 0).irradiance_at(n[:1]) + g.probe(1, 0, 0).irradiance_at(n[:1])) / 2
    assert np.allclose(mid, both[0], rtol=1e-12)
    # a flagged probe is skipped: the midpoint then takes the other one alone
    flagged = shbake.ProbeGrid(g.bbox, g.res, g.radiance, g.std_error,
                                     g.inside | (np.arange(27).reshape(3, 3, 3) == 0), g.meta)
    assert np.allclose(flagged.irradiance(((pos[0, 0, 0] + pos[1, 0, 0]) / 2)[None], n[:1])[0],
                       g.probe(1, 0, 0).irradiance_at(n[:1])[0], rtol=1e-12)
    assert np.isnan(g.irradiance([[5.0, 0, 0]], [[0, 1, 0]])).all()  # outside the bbox
    # info of a grid whose only figures belong to probes inside geometry: none to rank
    inside = shbake.ProbeGrid(g.bbox, g.res, g.radiance, g.std_error,
                                    np.arange(27).reshape(3, 3, 3) < 5, g.meta,
                                    truncation=np.where(np.arange(27).reshape(3, 3, 3) < 5, 0.1, np.nan),
                                    truncation_noise=np.zeros((3, 3, 3)))
    text = report.grid_info_text(inside, "g.npz")
    assert "undefined (no lit probe outside geometry)" in text and "worst probe" not in text


def test_grid_probe_matches_single_probe(grid):
    """A grid probe and a separately baked probe at the same point agree within their
    standard errors (different rays): grids are vectorized, not approximated."""
    x = tuple(grid.positions()[2, 1, 1])
    p = bake_probe(CBOX, x, spp=16, l_max=4, seed=5)
    z = (grid.radiance[2, 1, 1] - p.sh.radiance) / np.hypot(grid.std_error[2, 1, 1], p.std_error)
    assert math.sqrt(np.mean(z ** 2)) < 1.5 and np.abs(z).max() < 5


@pytest.mark.slow
def test_object_shaded_from_grid_matches_mitsuba_render(image_regression, tmp_path):
    """A small diffuse sphere placed in the room (scenes/cbox_sphere.xml), rendered by Mitsuba
    with full interreflection, against the same pixels shaded as albedo/π·E from a 3×3×3 probe
    grid baked in the empty room around it, through the regression harness.  Tolerance: the
    render's measured noise (random), plus the grid's error budget (systematic), measured at 24
    of the sphere's pixels against Mitsuba's own E(x, n) in the empty room: trilinear
    interpolation (E falls like 1/d² from the light: 21 % between the sphere's top and
    centre), l_max 4 truncation and probe noise together, and the measurement's own noise."""
    from shbake.color import luminance
    from shbake.compare import NORMAL_COHERENCE
    from shbake.render import render_passes

    mi = shbake.backend.mitsuba()
    centre, radius = np.array([0.3, -0.1, 0.2]), 0.1
    scene = mi.load_file(os.path.join(SCENES, "cbox_sphere.xml"), spp="256", size="48")
    beauty = render_passes(scene, 256, 8)
    aov = mi.load_dict({"type": "aov", "aovs": "pos:position,nn:sh_normal,al:albedo"})
    a = np.array(mi.render(scene, integrator=aov, spp=16, seed=99), dtype=np.float64)
    pos, nrm, alb = a[..., 0:3], a[..., 3:6], a[..., 6:9]
    on_sphere = np.abs(np.linalg.norm(pos - centre, axis=-1) - radius) < 1e-4
    mask = on_sphere & (np.linalg.norm(nrm, axis=-1) >= NORMAL_COHERENCE) & (beauty[..., 3].min(0) >= 1)
    assert mask.sum() > 500
    gt = beauty[..., :3].mean(0)
    noise = math.sqrt(np.mean(luminance(beauty[..., :3]).var(0, ddof=1)[mask] / 8)) / luminance(gt)[mask].mean()

    g = bake_grid(CBOX, tuple(centre - 0.15) + tuple(centre + 0.15), res=(3, 3, 3), spp=64, l_max=4)
    shade = np.zeros_like(gt)
    shade[mask] = alb[mask] / math.pi * g.irradiance(pos[mask], nrm[mask])

    pick = np.random.default_rng(5).choice(int(mask.sum()), 24, replace=False)
    xs = pos[mask][pick]
    ns = nrm[mask][pick] / np.linalg.norm(nrm[mask][pick], axis=-1, keepdims=True)
    truth = np.array([luminance(measure_irradiance(CBOX, x + 1e-3 * n, n[None], spp=1 << 15)[0])[0]
                      for x, n in zip(xs, ns)])
    ours = luminance(g.irradiance(xs, ns))
    budget = math.sqrt(np.mean((ours - truth) ** 2)) / truth.mean()
    assert budget < 0.05  # the grid is a usable approximation here at all

    ref = tmp_path / "groundtruth.exr"
    image_regression(gt, ref, noise=noise, regenerate=True)  # this run's truth, with its noise
    image_regression(shade, ref, noise=noise, systematic=budget, mask=mask)


def test_probe_and_grid_cli(tmp_path):
    out = tmp_path / "p.json"
    r = run_cli("probe", CBOX, "--at", "-0.3,0.2,0.1", "--spp", "16", "--lmax", "3", "-o", out)
    assert r.returncode == 0, r.stderr
    d = json.loads(out.read_text())
    assert np.array(d["std_error"]).shape == np.array(d["radiance"]).shape == (16, 3)
    assert d["source"]["position"] == [-0.3, 0.2, 0.1] and d["source"]["spp"] == 16
    assert shbake.read_json(out).std_error.shape == (16, 3)
    g = tmp_path / "g.npz"
    r = run_cli("grid", CBOX, "--bbox", "-0.5,-0.5,-0.5,0.5,0.5,0.5", "--res", "2,2,2",
                "--spp", "16", "-o", g)
    assert r.returncode == 0, r.stderr
    grid = load_grid(g)
    assert grid.radiance.shape == (2, 2, 2, 9, 3)
    assert grid.truncation.shape == (2, 2, 2) and np.isfinite(grid.truncation).all()
    assert grid.meta["l_high"] == 8 and "truncation error of E" in r.stderr
    assert grid.probe(1, 0, 1).diagnostics.truncation_rel_rmse == grid.truncation[1, 0, 1]
    r = run_cli("info", g)
    assert r.returncode == 0 and "probe grid 2x2x2" in r.stdout and "worst" in r.stdout
    assert f"worst {100 * grid.truncation.max():.3g}%" in r.stdout
    r = run_cli("probe", tmp_path / "nope.xml", "--at", "0,0,0")
    assert r.returncode == 2 and "no such scene file" in r.stderr
    r = run_cli("probe", CBOX, "--at", "0,0,0", "--spp", "10")
    assert r.returncode == 2 and "--spp 10 must be a multiple of --batches 16" in r.stderr

"""Ground truth: Mitsuba renders of diffuse convex objects against the SH reconstruction, with
the Monte-Carlo noise measured from independent passes (tolerances are stated against it)."""

import dataclasses
import json
import math
import os

import numpy as np
import pytest

import shbake
from shbake.compare import compare
from shbake.diagnostics import high_order, window_cost
from shbake.render import SCENES
from tests.helpers import ROOT, run_cli, sphere_rule, sun_map, write_exr

REFS = os.path.join(ROOT, "tests", "references")


@pytest.fixture(scope="module")
def sunny():
    return sun_map(64)  # 128×64, a soft sun of σ = 0.25 rad


@pytest.fixture(scope="module")
def reports(sunny):
    return {l: compare(sunny, l_max=l, spp=256, size=96, passes=8, seed=0) for l in (2, 8)}


def test_truncation_matches_prediction_at_l2(reports):
    """With 9 terms the error beyond noise is the L2 truncation error predicted from a
    high-order projection of the same map, without rendering."""
    m = reports[2].metrics
    assert m["predicted_truncation_rel_rmse"] > 2 * m["noise_rel_rmse"]  # the test means something
    # excess = sqrt(rel_rmse² - noise²); its statistical spread over ~5000 pixels is a few % of
    # the noise, plus the pixel-footprint averaging of normals (< 0.1 %): allow 10 %
    assert m["excess_rel_rmse"] == pytest.approx(m["predicted_truncation_rel_rmse"], rel=0.10)


def test_higher_order_falls_to_noise(reports):
    m = reports[8].metrics
    assert m["predicted_truncation_rel_rmse"] < 0.3 * m["noise_rel_rmse"]
    # rel_rmse² = noise² + truncation² (+ statistical spread of the noise estimate, a few %)
    assert m["rel_rmse"] < 1.1 * m["noise_rel_rmse"]
    assert reports[2].metrics["rel_rmse"] > 2 * m["rel_rmse"]


def test_noise_estimate_matches_independent_render(sunny, reports):
    """The noise measured from the passes predicts the RMS difference to an independent render
    (other seeds): sqrt(2)·noise, within 10 %."""
    a = reports[8]
    b = compare(sunny, l_max=8, spp=256, size=96, passes=8, seed=100)
    from shbake.color import luminance

    m = a.mask & b.mask
    d = luminance(a.groundtruth)[m] - luminance(b.groundtruth)[m]
    measured = math.sqrt(np.mean(d ** 2)) / luminance(a.groundtruth)[m].mean()
    assert measured == pytest.approx(math.sqrt(2) * a.metrics["noise_rel_rmse"], rel=0.10)


def test_mask_excludes_silhouette(reports):
    r = reports[2]
    assert r.metrics["pixels"] == int(r.mask.sum()) > 0.5 * math.pi * (96 / 2 * 0.75) ** 2
    partial = (r.coverage > 0) & (r.coverage < 1)
    assert partial.sum() > 100 and not (r.mask & partial).any()  # silhouette pixels excluded
    assert (r.coverage[r.mask] == 1).all()
    # limb pixels whose normals spread over more than ~3° are dropped too
    limb = (r.coverage == 1) & ~r.mask
    assert limb.sum() > 0


def test_sphere_prediction_formula_against_brute_force(sunny):
    """Σ Â_l² |L_lm|² / 4π equals the mean over the sphere of (E_high - E_lmax)² (luminance)."""
    high = shbake.bake(sunny, l_max=high_order(2))
    d, w = sphere_rule(high.l_max + 1)
    lum = np.array([0.2126, 0.7152, 0.0722])
    e_hi, e_lo = high.irradiance_at(d) @ lum, high.truncated(2).irradiance_at(d) @ lum
    mse = np.sum(w * (e_hi - e_lo) ** 2) / (4 * math.pi)
    mean = np.sum(w * e_hi) / (4 * math.pi)
    assert window_cost(high.radiance, 2, np.ones(3)) == pytest.approx(math.sqrt(mse) / mean, rel=1e-9)


def test_second_convex_shape_ellipsoid(sunny):
    """The ellipsoid's normals and albedo (0.6, 0.7, 0.8) come from Mitsuba's aov integrator;
    the SH shading of them matches the render to within the noise at l_max 8."""
    r = compare(sunny, scene=os.path.join(SCENES, "ellipsoid.xml"), l_max=8, spp=128, size=80)
    m = r.metrics
    assert m["pixels"] > 1500 and m["rel_rmse"] < 1.15 * m["noise_rel_rmse"]


@pytest.mark.parametrize("scene", ["sphere", "ellipsoid"])
def test_render_regression_against_stored_reference(image_regression, sunny, scene):
    """A re-render with other seeds matches the stored reference within the recorded noise.
    Regenerate: python3 -m pytest tests/test_compare.py -k regression --shbake-regenerate"""
    r = compare(sunny, scene=os.path.join(SCENES, f"{scene}.xml"), l_max=2, spp=128, size=48,
                passes=4, seed=1000)
    image_regression(r.groundtruth, os.path.join(REFS, f"{scene}_sun_48.exr"),
                     noise=r.metrics["noise_rel_rmse"], mask=r.mask)


def test_regression_helper_catches_a_change(sunny, tmp_path):
    from shbake.testing import assert_image_matches, read_reference

    ref = os.path.join(REFS, "sphere_sun_48.exr")
    img, noise = read_reference(ref)
    assert 0 < noise < 0.2 and img.shape == (48, 48, 3)
    r = compare(sunny, scene=os.path.join(SCENES, "sphere.xml"), l_max=2, spp=128, size=48,
                passes=4, seed=2000)  # a fresh render passes ...
    assert_image_matches(r.groundtruth, ref, noise=r.metrics["noise_rel_rmse"], mask=r.mask)
    with pytest.raises(AssertionError, match=r"mean relative difference \+0.0[45]") as e:
        assert_image_matches(r.groundtruth * 1.05, ref, noise=r.metrics["noise_rel_rmse"],
                             mask=r.mask, output_dir=tmp_path)  # ... 5 % brighter does not
    assert os.path.exists(tmp_path / "sphere_sun_48.diff.exr") and "wrote" in str(e.value)
    assert os.path.getsize(ref) < 20_000  # references stay small


def test_compare_cli_report(tmp_path, sunny):
    env = write_exr(tmp_path / "sun.exr", {"RGB": sunny})
    out = tmp_path / "report"
    r = run_cli("compare", env, "-o", out, "--lmax", "2", "--spp", "64", "--size", "48",
                "--passes", "4")
    assert r.returncode == 0, r.stderr
    # stderr is a pipe here, not a terminal: no progress bar, just the one summary line
    assert r.stderr.count("\n") == 1 and "wrote" in r.stderr and "spp/s" not in r.stderr
    assert json.loads(r.stdout)["pixels"] > 0
    names = sorted(os.listdir(out))
    assert names == ["error.exr", "groundtruth.exr", "mask.exr", "metrics.json", "sh.exr",
                     "sheet.png"]
    m = json.loads((out / "metrics.json").read_text())
    for key in ("rel_rmse", "max_rel_err", "noise_rel_rmse", "l_max", "spp", "size", "pixels",
                "predicted_truncation_rel_rmse", "predicted_truncation_rel_rmse_sphere"):
        assert key in m
    assert (out / "sheet.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    gt = shbake.read_exr(out / "groundtruth.exr").pixels
    assert gt.shape == (48, 48, 3)
    # --tol judges the error beyond noise: the 9-term error here is far above 1e-4
    r = run_cli("compare", env, "-o", tmp_path / "r2", "--spp", "64", "--size", "48",
                "--passes", "4", "--tol", "1e-4", "-q")
    assert r.returncode == 1 and "FAIL" in r.stderr
    # metrics.json is deterministic: the same inputs and seed give the same file, timings apart
    again = json.loads((tmp_path / "r2" / "metrics.json").read_text())
    assert {k: v for k, v in again.items() if k != "timings"} == \
        {k: v for k, v in m.items() if k != "timings"}


def test_compare_bad_scene(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<scene version='3.0.0'><shape type='nope'/></scene>")
    r = run_cli("compare", "-o", tmp_path / "r", "--scene", bad, "--spp", "8", "--passes", "2")
    assert r.returncode == 2 and str(bad) in r.stderr and r.stderr.count("\n") == 1


def test_diff_cli(tmp_path, rng):
    a = rng.uniform(0.5, 1.0, (20, 30, 3)).astype(np.float32)
    pa = write_exr(tmp_path / "a.exr", {"RGB": a})
    pb = write_exr(tmp_path / "b.exr", {"RGB": a * 1.001})
    pc = write_exr(tmp_path / "c.exr", {"RGB": a * 1.2})
    assert run_cli("diff", pb, pa).returncode == 0
    r = run_cli("diff", pc, pa, "--diff-image", tmp_path / "d.exr")
    assert r.returncode == 1 and "FAIL" in r.stdout
    d = shbake.read_exr(tmp_path / "d.exr").pixels
    assert np.allclose(d, a * 1.2 - a, atol=1e-6)
    assert run_cli("diff", pc, pa, "--metric", "psnr", "--tol", "10").returncode == 0
    assert run_cli("diff", pc, pa, "--metric", "max-rel", "--tol", "0.21").returncode == 0
    mask = np.zeros((20, 30, 3), np.float32)
    mask[:5] = 1
    c2 = a.copy()
    c2[10:] *= 3  # differs only outside the mask
    pm, pc2 = write_exr(tmp_path / "m.exr", {"RGB": mask}), write_exr(tmp_path / "c2.exr", {"RGB": c2})
    assert run_cli("diff", pc2, pa).returncode == 1
    assert run_cli("diff", pc2, pa, "--mask", pm).returncode == 0
    small = write_exr(tmp_path / "s.exr", {"RGB": a[:10]})
    r = run_cli("diff", small, pa)
    assert r.returncode == 2 and "differ in size" in r.stderr


def test_diff_files_rule_and_verdict(tmp_path, rng):
    """The tolerance rule is the library's: each metric's default, never a negative one for an
    error metric (refused naming tol= before any file is read), and the verdict as a Diff."""
    from shbake.imagediff import DEFAULT_TOL, Diff, check_tol, diff_files, metric

    assert check_tol("rel-rmse") == DEFAULT_TOL["rel-rmse"] and check_tol("psnr", -3) == -3.0
    missing = tmp_path / "missing.exr"  # never opened: the rule is checked first
    with pytest.raises(shbake.UsageError, match=r"^tol= for metric=max-rel must be >= 0 .*got -1$"):
        diff_files(missing, missing, "max-rel", tol=-1)
    with pytest.raises(shbake.UsageError, match="tol must be a finite number"):
        diff_files(missing, missing, tol=float("nan"))
    with pytest.raises(shbake.UsageError, match="metric must be one of rel-rmse, psnr, max-rel"):
        diff_files(missing, missing, "rmse")
    a = rng.uniform(0.5, 1.0, (8, 12, 3)).astype(np.float32)
    pa, pc = write_exr(tmp_path / "a.exr", {"RGB": a}), write_exr(tmp_path / "c.exr", {"RGB": a * 1.2})
    d = diff_files(pc, pa)
    assert isinstance(d, Diff) and d.metric == "rel-rmse" and d.tol == 0.01 and not d.passed
    assert d.value == metric(a * 1.2, a) > 0.2
    assert diff_files(pc, pa, "psnr", tol=10).passed and diff_files(pa, pa, "psnr").passed
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.passed = True


def test_compare_sun_on_the_default_sky():
    """Issue 17, point 3 by render: on the default sky at l_max 2, SH + the sun's directional
    light is ≤ 0.4× the plain SH's error beyond the render's measured noise (measured at 128²,
    256 spp: 7.7 % against 0.8 %; here 64², 128 spp, noise ≈ 6 %, so the excess of SH + light
    is mostly noise and the bound holds with room), and its E ≥ 0."""
    r = compare(None, l_max=2, spp=128, size=64, passes=4, seed=0, lights=1)
    m, lit = r.metrics, r.metrics["lights"]
    print(f"SH excess {m['excess_rel_rmse']:.4f}, SH + light excess {lit['excess_rel_rmse']:.4f}, "
          f"noise {m['noise_rel_rmse']:.4f}")
    assert lit["count"] == 1 and min(lit["min_irradiance"]) >= 0
    assert lit["excess_rel_rmse"] <= 0.4 * m["excess_rel_rmse"]
    assert lit["rel_rmse"] < m["rel_rmse"]
    assert r.files() == ("groundtruth.exr", "sh.exr", "sh_lights.exr", "error.exr", "mask.exr",
                         "sheet.png", "metrics.json")


def test_sheet_titles_panels_and_marks(tmp_path):
    """Issue 17, point 6: a 48 px render gives panels of ≥ 256 px (nearest, 6×), one per title,
    each title drawn (dark pixels in its title band), the metrics printed under the panels, and
    the light's ring marked on the panels facing it."""
    from PIL import Image

    from shbake.sheet import MIN_PANEL, TITLE_H, GAP, metric_lines, panel_titles

    # a sun of σ = 3° in front of the camera (which looks along -z from +z)
    env = write_exr(tmp_path / "sun.exr", {"RGB": sun_map(64, sun=(0.25, 0.4, 0.88), sigma=0.05,
                                                         power=400.0)})
    out = tmp_path / "report"
    r = run_cli("compare", env, "-o", out, "--sun", "--spp", "64", "--size", "48", "--passes", "4")
    assert r.returncode == 0, r.stderr
    assert sorted(os.listdir(out)) == ["error.exr", "groundtruth.exr", "mask.exr", "metrics.json",
                                       "sh.exr", "sh_lights.exr", "sheet.png"]
    m = json.loads((out / "metrics.json").read_text())
    titles = panel_titles(m, True)
    assert titles[0].startswith("ground truth") and titles[2].startswith("SH + lights (1)")
    sheet = np.asarray(Image.open(out / "sheet.png").convert("RGB"))
    w = 48 * math.ceil(MIN_PANEL / 48)
    assert w >= MIN_PANEL and sheet.shape[1] >= len(titles) * (w + GAP)
    lines = metric_lines(m)
    assert sheet.shape[0] >= TITLE_H + w + 18 * len(lines)
    assert any("SH + 1 light" in line for line in lines) and any("light 1:" in line for line in lines)
    for p in range(len(titles)):
        band = sheet[:TITLE_H, p * (w + GAP):p * (w + GAP) + w]
        assert (band.min(axis=-1) < 100).sum() > 20, f"panel {p} has no title drawn"
    # the panels are the renders upscaled by whole pixels: 6×6 blocks of equal values (the
    # error panel, which carries no ring marks)
    x = 3 * (w + GAP)
    err = sheet[TITLE_H:TITLE_H + w, x:x + w].astype(int)
    assert np.array_equal(err[::6, ::6].repeat(6, 0).repeat(6, 1), err)
    # the sun faces the sphere's visible side: a ring in the mark colour on the three renders
    mark = np.all(np.abs(sheet.astype(int) - (0, 217, 242)) < 8, axis=-1)[TITLE_H:TITLE_H + w]
    for p in range(3):
        assert mark[:, p * (w + GAP):p * (w + GAP) + w].sum() > 20, p
    assert mark[:, x:x + w].sum() == 0

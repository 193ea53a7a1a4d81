"""The fit's refit renders (Fit.refit) and its sheet (shbake.fitsheet, ``shbake fit --sheet``).

The refit render is F + Σ a_k B_k of eq. (1), computed from the basis renders; here it is
checked against an independent render of the scene under the fitted coefficients (a lat-long
map of their SH reconstruction) and against the fit's own residuals, and the sheet's pixels
against the tone map its docstring states.  The scene is test_fit_gltf's glTF sphere.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from PIL import Image

import shbake
from shbake import fitsheet
from shbake.color import luminance, srgb_encode
from shbake.conventions import latlong_directions
from shbake.fit import Refit
from shbake.reconstruct import eval_sh
from tests.helpers import run_cli, sunny
from tests.test_fit_gltf import DEPTH, FIT_SEED, FIT_SPP, SIZE, render_views, sphere, sphere_gltf

__all__ = ["sphere"]  # the fixture, shared with test_fit_gltf


def _rmse(ref: Refit) -> float:
    m = ref.fitted
    err = (ref.image - ref.render)[m].astype(np.float64)
    return float(np.sqrt((err ** 2).mean()) / np.abs(ref.image[m].astype(np.float64)).mean())


def test_refit_is_the_scene_under_the_fitted_lighting(sphere):
    """Each refit render against the glTF scene rendered (256 spp, its own seeds) under the
    lat-long map of the fitted coefficients' SH (what the coefficients say the lighting is):
    their mean difference over a view's 1024 pixels is within 4 standard errors of its mean
    (measured t -0.63 and -0.54) and the RMS difference is the renders' noise (measured 6.0%
    and 6.4% of the mean, where the input image's own RMS difference from that render is 5.7%
    and 6.8%); the same render under the map 3% brighter is 15.3 and 14.4 standard errors off
    (1% brighter: 4.7 and 4.5), so the test can fail.  Also the refit's residual is the
    fit's reported one (to float32 rounding)."""
    _, gl, _, result, _, _ = sphere
    d = latlong_directions(128, 64)
    env = np.maximum(eval_sh(result.sh.radiance, d.reshape(-1, 3)).reshape(64, 128, 3), 0)
    for scale, ok in ((1.0, True), (1.03, False)):
        renders = render_views(gl, (scale * env).astype(np.float32), spp=256, seed=77)
        for ref, img in zip(result.refit, renders):
            m = ref.fitted
            diff = (img - ref.render)[m].mean(axis=1)
            t = diff.mean() / (diff.std(ddof=1) / math.sqrt(diff.size))
            assert (abs(t) < 4) == ok, (scale, t)
            if ok:
                rms = math.sqrt((diff ** 2).mean()) / float(img[m].mean())
                assert rms < 0.1, rms
    for ref, res, n in zip(result.refit, result.residual, result.pixels):
        assert ref.render.shape == (SIZE, SIZE, 3) and ref.render.dtype == np.float32
        assert int(ref.fitted.sum()) == n
        assert math.isclose(_rmse(ref), res, rel_tol=1e-4), (_rmse(ref), res)
    assert "refit" not in result.to_dict()


def _expected(value, k) -> np.ndarray:
    return np.round(255 * srgb_encode(np.clip(np.maximum(value, 0) * k, 0, 1))).astype(int)


def test_the_sheet_shows_input_refit_and_residual(sphere):
    """The sheet's pixels: the input and refit panels are the sRGB encoding of the image and
    the prediction under the row's exposure (0.9 / the 99th percentile of the fitted input's
    luminance, computed here); the residual panel is white where input == refit, red where
    the input is brighter, blue where darker; a pixel not fitted is grey (0.35) in the refit
    and residual panels and dimmed halfway to it in the input."""
    _, _, _, result, _, _ = sphere
    sheet = fitsheet.render(result).astype(int)
    rows, shape, _ = fitsheet.layout(result)
    assert sheet.shape == shape + (3,) and len(rows) == 2
    i, j = SIZE // 2, SIZE // 3  # on the sphere
    for row in rows:
        ref = result.refit[row.index]
        k = 0.9 / np.percentile(luminance(ref.image[ref.fitted]), 99)
        assert math.isclose(row.exposure, k, rel_tol=1e-9)
        assert (sheet[row.at(0, i, j)] == _expected(ref.image[i, j], k)).all()
        assert (sheet[row.at(1, i, j)] == _expected(ref.render[i, j], k)).all()
    # a refit equal to the input but at two pixels, one pixel not fitted
    ref = result.refit[0]
    render = ref.image.copy()
    render[5, 5] *= 0.5
    render[6, 6] *= 2.0
    fitted = ref.fitted.copy()
    fitted[9, 9] = False
    fake = dataclasses.replace(result, refit=(Refit(ref.name, ref.image, render, fitted),))
    sheet = fitsheet.render(fake).astype(int)
    row = fitsheet.layout(fake)[0][0]
    assert (sheet[row.at(2, i, j)] == 255).all()  # input == refit: white
    red, blue = sheet[row.at(2, 5, 5)], sheet[row.at(2, 6, 6)]
    assert red[0] > 200 > red[2] and blue[2] > 200 > blue[0], (red, blue)
    grey = round(255 * 0.35)
    assert (sheet[row.at(1, 9, 9)] == grey).all() and (sheet[row.at(2, 9, 9)] == grey).all()
    k = row.exposure
    dim = np.round(255 * 0.5 * (srgb_encode(ref.image[9, 9] * k) + 0.35)).astype(int)
    assert (np.abs(sheet[row.at(0, 9, 9)] - dim) <= 1).all()


def test_many_or_large_images_stay_readable(sphere):
    """Ten images: the eight with the largest residual, in order, and the footer says two
    are left out; a 1000-pixel-wide image is shown every third pixel (under 384)."""
    _, _, _, result, _, _ = sphere
    ref = result.refit[0]
    many = dataclasses.replace(result, refit=(ref,) * 10,
                               residual=(0.1, 0.5, 0.2, 0.05, 0.3, 0.4, 0.6, 0.7, 0.8, 0.9))
    rows, _, lines = fitsheet.layout(many)
    assert [r.index for r in rows] == [1, 2, 4, 5, 6, 7, 8, 9]
    assert "2 more image(s) not shown" in lines[-1]
    big = np.ones((200, 1000, 3), np.float32)
    wide = dataclasses.replace(result, refit=(Refit("wide", big, big, np.ones((200, 1000),
                                                                              bool)),))
    rows, (h, w), _ = fitsheet.layout(wide)
    assert rows[0].step == 3 and rows[0].scale == 1 and w < 3 * 400 + 100
    assert fitsheet.render(wide).shape == (h, w, 3)


def test_the_command_line_writes_the_sheet(sphere, tmp_path):
    """``--sheet`` writes the PNG (its refit panel the library's to the 8-bit level: the same
    seeds give the same fit); a sheet on -o's path, not a .png, or where no file can be
    written is one line, exit 2, before any work, and nothing is written."""
    _, gl, paths, result, _, _ = sphere
    images = ["--image", paths[0], "--image", paths[1]]
    out, png = tmp_path / "fit.json", tmp_path / "sheet.png"
    common = ("--lmax", "2", "--spp", str(FIT_SPP), "--seed", str(FIT_SEED), "--max-depth",
              str(DEPTH))
    r = run_cli("fit", gl, *images, *common, "-o", out, "--sheet", png)
    assert r.returncode == 0 and "wrote " + str(png) in r.stderr, r.stderr
    got = np.asarray(Image.open(png).convert("RGB")).astype(int)
    want = fitsheet.render(result).astype(int)
    assert got.shape == want.shape
    row = fitsheet.layout(result)[0][1]
    assert np.abs(got[row.at(1, 16, 10)] - want[row.at(1, 16, 10)]).max() <= 1
    blocker = tmp_path / "file"
    blocker.write_text("x")
    fresh = tmp_path / "never.json"
    for o, sheet, says in ((tmp_path / "s.png", tmp_path / "s.png",
                            "-o ends in .png, but the file is text (.json)"),
                           (fresh, tmp_path / "s.jpg", "*.png"),
                           (fresh, blocker / "s.png", "s.png"),
                           (fresh, tmp_path / "view0.png", "--sheet is also an input")):
        r = run_cli("fit", gl, *images, *(["--image", sheet] if "input" in says else []),
                    "--lmax", "0", "--spp", "2", "--passes", "2", "-o", o, "--sheet", sheet)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and says in lines[0], r.stderr
        assert not fresh.exists() and not (tmp_path / "s.png").exists()
    assert not (tmp_path / "s.jpg").exists()
    with pytest.raises(shbake.UsageError, match="no refit renders"):
        shbake.fit.write_sheet(dataclasses.replace(result, refit=()), tmp_path / "x.png")


def test_a_fitted_light_is_in_the_refit(tmp_path):
    """lights=1 on the glTF sphere under tests.helpers.sunny: the refit holds the light's
    column too (its residual is the fit's, which fit_light computes with the light), and the
    sheet draws it."""
    gl = sphere_gltf(tmp_path / "sun.gltf")
    env, _ = sunny(256)
    images = render_views(gl, env, spp=64)
    r = shbake.fit(gl, images, l_max=1, spp=16, passes=2, lights=1, max_depth=DEPTH)
    assert len(r.sh.lights) == 1
    for ref, res in zip(r.refit, r.residual):
        assert math.isclose(_rmse(ref), res, rel_tol=1e-4), (_rmse(ref), res)
    # without the light's column the refit would miss the sun's light: far larger residual
    assert max(r.residual) < 0.2, r.residual
    shbake.fit.write_sheet(r, tmp_path / "sun.png")
    assert Image.open(tmp_path / "sun.png").size[0] > 3 * 256

"""Outputs are what their names say (from the user-path issue, point 2): a ``.png`` is a real
8-bit PNG preview with its tone map stated in its text chunk, decoded here by Pillow and checked
pixel by pixel against the stated rule computed independently (own sRGB curve, own percentile;
tolerance: one 8-bit level, for rounding); an extension no writer knows is refused before any
work; ``.exr`` and ``.hdr`` stay what they were."""

import os
import re

import numpy as np
import pytest
from PIL import Image

import shbake
from tests.helpers import run_cli, sun_map, write_exr


def _srgb(v):
    """IEC 61966-2-1, written out here (not shbake's)."""
    v = np.clip(v, 0.0, 1.0)
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)


def _expected(linear):
    """The stated tone map: k = 0.9 / p99(Rec.709 luminance), negatives 0, clip, sRGB, 8 bits."""
    lin = np.asarray(linear, np.float64)
    lum = lin @ np.array([0.2126, 0.7152, 0.0722])
    k = 0.9 / np.percentile(lum[np.isfinite(lum)], 99)
    return np.round(255 * _srgb(np.maximum(np.nan_to_num(lin, nan=0.0), 0) * k)), k


def _decoded(path, size):
    im = Image.open(path)
    assert im.format == "PNG" and im.mode == "RGB" and im.size == size
    text = im.text["tonemap"]
    assert "99th percentile" in text and "sRGB" in text and "8 bits" in text
    k = float(re.search(r"in this file k = ([0-9.eE+-]+)$", text).group(1))
    return np.asarray(im, np.float64), k


def _check(path, linear):
    want, k_want = _expected(linear)
    got, k = _decoded(path, (linear.shape[1], linear.shape[0]))
    assert k == pytest.approx(k_want, rel=1e-7)
    assert np.abs(got - want).max() <= 1  # rounding of the last level only
    assert got.min() < got.max()  # a picture, not a flat field


def test_write_image_png_is_a_stated_8bit_preview(tmp_path):
    img = sun_map(16)
    img[0, 0] = [-1.0, np.nan, 2.0]  # negative and non-finite values show as 0
    shbake.write_image(tmp_path / "x.png", img)
    _check(tmp_path / "x.png", img)
    assert os.listdir(tmp_path) == ["x.png"]


def test_bake_irradiance_map_png(tmp_path):
    src = write_exr(tmp_path / "s.exr", {"RGB": sun_map(16)})
    r = run_cli("bake", src, "-o", tmp_path / "s.json", "--irradiance-map", tmp_path / "irr.png",
                "--size", "64x32", "-q")
    assert r.returncode == 0, r.stderr
    _check(tmp_path / "irr.png", shbake.read_json(tmp_path / "s.json").irradiance_map(64, 32))


def test_diff_image_png_shows_the_absolute_difference(tmp_path):
    a, b = sun_map(8), sun_map(8, sun=(-0.3, 0.5, 0.8))
    pa, pb = write_exr(tmp_path / "a.exr", {"RGB": a}), write_exr(tmp_path / "b.exr", {"RGB": b})
    r = run_cli("diff", pa, pb, "--diff-image", tmp_path / "d.png")
    assert r.returncode == 1, r.stderr  # they differ
    _check(tmp_path / "d.png", np.abs(a.astype(np.float64) - b))
    r = run_cli("diff", pa, pb, "--diff-image", tmp_path / "d.exr")  # the EXR keeps the sign
    assert np.allclose(shbake.read_image(tmp_path / "d.exr").pixels, a - b)


@pytest.mark.parametrize("ext", [".tif", ".jpg", ".xyz", ""])
def test_unknown_extensions_are_refused_before_work(tmp_path, ext):
    src = write_exr(tmp_path / "s.exr", {"RGB": sun_map(8)})
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(shbake.UsageError, match=r"must end in an image extension "
                                                r"\(\.exr, \.hdr, \.pic, \.rgbe, \.png\)"):
        shbake.write_image(out / f"x{ext}", sun_map(8))
    for args in (("bake", src, "--irradiance-map", out / f"e{ext}", "-o", out / "s.json"),
                 ("diff", src, src, "--diff-image", out / f"d{ext}"),
                 ("convert", src, "--to", "latlong", "-o", out / f"c{ext}")):
        r = run_cli(*args)
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert ".exr, .hdr, .pic, .rgbe, .png" in r.stderr and "Traceback" not in r.stderr
        assert os.listdir(out) == [], args


def test_exr_and_hdr_are_unchanged(tmp_path):
    img = sun_map(8)
    for ext, fmt in ((".exr", "exr"), (".hdr", "hdr")):
        shbake.write_image(tmp_path / f"x{ext}", img)
        assert shbake.images.sniff(tmp_path / f"x{ext}") == fmt
        back = shbake.read_image(tmp_path / f"x{ext}").pixels
        assert np.allclose(back, img, rtol=1e-2 if fmt == "hdr" else 0, atol=1e-3 if fmt == "hdr" else 0)
    r = run_cli("convert", tmp_path / "x.exr", "--to", "latlong", "-o", tmp_path / "c.png")
    assert r.returncode == 0 and Image.open(tmp_path / "c.png").mode == "RGB"

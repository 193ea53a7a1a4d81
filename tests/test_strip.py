"""OpenEXR's cube-face strip (shbake.layouts.strip, ``envmap = cube``): every pixel pinned
against OpenEXR's ImfEnvmap.cpp (``CubeMap::pixelPosition`` and ``CubeMap::direction``),
written out literally below; exact projection; conversion; and the header attribute honoured by
``--layout auto``."""

import math

import numpy as np
import pytest

import shbake
from tests.helpers import run_cli, sun_map, write_exr


def exr_pixel_position(face, pif, n):
    """OpenEXR CubeMap::pixelPosition: (x, y) in the strip of position-in-face pif (px, py)."""
    min_x, min_y = 0, face * n  # dataWindowForFace
    max_x, max_y = n - 1, face * n + n - 1
    px, py = pif
    return {0: (min_x + py, max_y - px), 1: (max_x - py, max_y - px), 2: (min_x + px, max_y - py),
            3: (min_x + px, min_y + py), 4: (max_x - px, max_y - py), 5: (min_x + px, max_y - py)}[face]


def exr_direction(face, pif, n):
    """OpenEXR CubeMap::direction(face, dataWindow, positionInFace)."""
    x, y = pif[0] / (n - 1) * 2 - 1, pif[1] / (n - 1) * 2 - 1
    return {0: (1, x, y), 1: (-1, x, y), 2: (x, 1, y), 3: (x, -1, y), 4: (x, y, 1), 5: (x, y, -1)}[face]


def test_strip_mapping_pinned_to_openexr_for_every_pixel(rng):
    n = 5
    strip = rng.uniform(0.5, 2.0, (6 * n, n, 3)).astype(np.float32)
    env = shbake.layouts.from_image(strip, "strip")
    dirs, want = [], []
    for face in range(6):  # inner pixels: an edge pixel's direction lies on two faces
        for px in range(1, n - 1):
            for py in range(1, n - 1):
                x, y = exr_pixel_position(face, (px, py), n)
                d = np.array(exr_direction(face, (px, py), n), float)
                dirs.append(d / np.linalg.norm(d))
                want.append(strip[y, x])
    got = env.radiance(np.array(dirs))  # bilinear at a texel centre is the texel itself
    assert np.allclose(got, np.array(want), rtol=0, atol=1e-6)


def test_strip_single_texel_projects_towards_openexr_direction():
    n = 6
    for face in range(6):
        strip = np.zeros((6 * n, n, 3), np.float32)
        x, y = exr_pixel_position(face, (1, 2), n)  # an inner texel: its centroid is its centre
        strip[y, x] = 1.0
        sh = shbake.bake(strip, l_max=1, layout="strip", diagnostics=False)
        r = sh.radiance[:, 0]
        got = np.array([-r[3], -r[1], r[2]])  # Y_1 = ½√(3/π)(-y, z, -x): direction of the lobe
        want = np.array(exr_direction(face, (1, 2), n), float)
        cos = got @ want / np.linalg.norm(got) / np.linalg.norm(want)
        assert cos > math.cos(math.radians(2.0)), (face, cos)  # a texel spans ~18 degrees


def test_strip_constant_map_is_exact():
    c = np.array([0.5, 1.0, 2.0], np.float32)
    sh = shbake.bake(np.broadcast_to(c, (6 * 7, 7, 3)).copy(), l_max=4, layout="strip")
    want = 2 * math.sqrt(math.pi) * c.astype(np.float64)  # (float64: NumPy 2 keeps float32 here)
    assert np.allclose(sh.radiance[0], want, rtol=1e-12, atol=0)  # the texels cover 4π exactly
    assert np.abs(sh.radiance[1:]).max() < 1e-12


def test_strip_bakes_like_the_latlong_it_was_made_from(tmp_path):
    src = write_exr(tmp_path / "sky.exr", {"RGB": sun_map(128)})
    ref = shbake.bake(src, l_max=4, diagnostics=False).radiance
    errs = []
    for size in (32, 64, 128):
        out = tmp_path / f"s{size}.exr"
        shbake.convert(src, "strip", out, size=size)
        sh = shbake.bake(str(out), l_max=4, diagnostics=False)
        assert sh.source.layout == "strip" and sh.source.layout_by == "envmap attribute"
        errs.append(np.abs(sh.radiance - ref).max() / np.abs(ref[0]).max())
    # the conversion's own resampling error, falling with size (measured 2.4e-3, 5.5e-4, 7.4e-5;
    # the same 4-8x per doubling as the other cube layouts)
    assert errs[2] < 2e-4 and errs[0] > 3 * errs[1] > 9 * errs[2], errs


def test_envmap_attribute_decides_auto(tmp_path, rng):
    import OpenEXR

    img = rng.uniform(0.5, 1.0, (8, 16, 3)).astype(np.float32)
    p = write_exr(tmp_path / "ll.exr", {"RGB": img}, {"envmap": OpenEXR.ENVMAP_LATLONG})
    assert shbake.bake(p).source.layout_by == "envmap attribute"
    p = write_exr(tmp_path / "wrong.exr", {"RGB": img}, {"envmap": OpenEXR.ENVMAP_CUBE})
    with pytest.raises(shbake.InputError, match=r"wrong.exr: header attribute envmap = cube says "
                                                r"strip \(N x 6N\), but the image is 16x8"):
        shbake.bake(p)
    assert shbake.bake(p, layout="latlong").source.layout == "latlong"  # explicit wins
    s = write_exr(tmp_path / "strip.exr", {"RGB": rng.uniform(0.5, 1, (24, 4, 3)).astype(np.float32)})
    assert shbake.bake(s).source.layout_by == "shape"  # 1:6 without the attribute
    r = run_cli("bake", s, "-o", tmp_path / "s.json")
    assert r.returncode == 0 and "layout strip (auto)" in r.stderr
    r = run_cli("bake", tmp_path / "wrong.exr", "-o", tmp_path / "w.json")
    assert r.returncode == 2 and "header attribute envmap = cube" in r.stderr


def test_convert_to_strip_writes_the_attribute_and_reads_back(tmp_path):
    import OpenEXR

    src = write_exr(tmp_path / "sky.exr", {"RGB": sun_map(32)})
    out = tmp_path / "strip.exr"
    r = run_cli("convert", src, "--to", "strip", "--size", "16", "-o", out)
    assert r.returncode == 0, r.stderr
    header = OpenEXR.File(str(out), header_only=True).header()
    assert header["envmap"] == OpenEXR.ENVMAP_CUBE
    assert shbake.read_image(str(out)).pixels.shape == (96, 16, 3)
    back = tmp_path / "back.exr"
    assert run_cli("convert", out, "--to", "latlong", "-o", back, "--size", "32").returncode == 0
    assert OpenEXR.File(str(back), header_only=True).header()["envmap"] == OpenEXR.ENVMAP_LATLONG

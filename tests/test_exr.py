"""OpenEXR files (shbake.exr; chromaticities through shbake.color): reading and writing,
channel layouts, pixel types, compressions, chromaticities (against mi.Bitmap, which is what
Mitsuba's envmap loads), the non-contiguous-array pitfall, bad files."""

import os

import numpy as np
import pytest

import shbake
from shbake.color import chroma_to_rec709
from shbake.exr import read_exr, write_exr
from tests.helpers import huge_header_file as _huge_header_file
from tests.helpers import write_exr as raw_write

REC2020 = (0.708, 0.292, 0.170, 0.797, 0.131, 0.046, 0.3127, 0.3290)
ACES_AP0 = (0.7347, 0.2653, 0.0, 1.0, 0.0001, -0.077, 0.32168, 0.33767)  # D60 white


@pytest.fixture
def img(rng):
    return rng.uniform(0.0, 4.0, (6, 12, 3)).astype(np.float32)


def test_rgb_float_and_half(tmp_path, img):
    import OpenEXR

    for comp in ("ZIP", "PIZ", "ZSTD", "NO", "RLE", "PXR24"):
        p = raw_write(tmp_path / f"{comp}.exr", {"RGB": img},
                      {"compression": getattr(OpenEXR, f"{comp}_COMPRESSION")})
        got = read_exr(p).pixels
        tol = 1e-3 if comp == "PXR24" else 0  # PXR24 keeps 24 of float32's 32 bits
        assert got.dtype == np.float32 and np.allclose(got, img, rtol=tol, atol=0), comp
    p = raw_write(tmp_path / "half.exr", {"RGB": img.astype(np.float16)})
    env = read_exr(p)
    assert env.pixels.dtype == np.float32 and env.source.pixel_type == "float16"
    assert np.array_equal(env.pixels, img.astype(np.float16).astype(np.float32))


def test_rgba_separate_and_luminance(tmp_path, img):
    rgba = np.concatenate([img, np.full(img.shape[:2] + (1,), 0.25, np.float32)], -1)
    assert np.array_equal(read_exr(raw_write(tmp_path / "a.exr", {"RGBA": rgba})).pixels, img)
    sep = {c: img[..., i] for i, c in enumerate("RGB")}
    assert np.array_equal(read_exr(raw_write(tmp_path / "s.exr", sep)).pixels, img)
    y = img[..., 1]
    env = read_exr(raw_write(tmp_path / "y.exr", {"Y": y}))
    assert env.source.channels == "Y" and np.array_equal(env.pixels, np.stack([y] * 3, -1))


@pytest.mark.parametrize("chroma", [REC2020, ACES_AP0])
def test_chromaticities_converted_like_mitsuba(mi, tmp_path, img, chroma):
    p = raw_write(tmp_path / "c.exr", {"RGB": img}, {"chromaticities": chroma})
    env = read_exr(p)
    ref = np.asarray(mi.Bitmap(p))[..., :3]
    assert env.source.converted_to == "rec709"
    assert np.abs(env.pixels - ref).max() < 1e-6 * np.abs(ref).max()  # float32 rounding
    assert np.abs(env.pixels - img).max() > 0.1  # and it did change something


def test_rec709_chromaticities_untouched(tmp_path, img):
    p = raw_write(tmp_path / "r.exr", {"RGB": img},
                  {"chromaticities": (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)})
    env = read_exr(p)
    assert env.source.converted_to is None and np.array_equal(env.pixels, img)


def test_conversion_matrix_keeps_white_with_same_white_point():
    m = chroma_to_rec709(REC2020)  # both D65: white stays white
    assert np.allclose(m @ np.ones(3), 1.0, atol=1e-6)


def test_write_noncontiguous_array_roundtrips(tmp_path, img):
    rgba = np.concatenate([img, np.ones(img.shape[:2] + (1,), np.float32)], -1)
    view = rgba[..., :3]  # the pitfall: a non-contiguous view
    assert not view.flags["C_CONTIGUOUS"]
    write_exr(tmp_path / "v.exr", view)
    assert np.array_equal(read_exr(tmp_path / "v.exr").pixels, img)


def test_bake_path_equals_bake_array(tmp_path, img):
    img = np.ascontiguousarray(np.repeat(img, 2, 0)[:6].repeat(1, 1))  # any 2:1 map
    p = raw_write(tmp_path / "m.exr", {"RGB": img})
    assert np.array_equal(shbake.bake(p, l_max=3).radiance, shbake.bake(img, l_max=3).radiance)


def bad_file(tmp_path, name, data: bytes):
    p = tmp_path / name
    p.write_bytes(data)
    return str(p)


@pytest.mark.parametrize("kind", ["missing", "directory", "empty", "random", "png", "truncated"])
def test_bad_files_raise_one_line_input_error(tmp_path, img, kind, rng):
    if kind == "missing":
        p, pat = str(tmp_path / "nope.exr"), "no such file"
    elif kind == "directory":
        p, pat = str(tmp_path), "is a directory"
    elif kind == "empty":
        p, pat = bad_file(tmp_path, "e.exr", b""), "empty file"
    elif kind == "random":
        p, pat = bad_file(tmp_path, "r.exr", rng.bytes(4096)), "bad magic number"
    elif kind == "png":
        p, pat = bad_file(tmp_path, "p.exr", b"\x89PNG\r\n\x1a\n" + rng.bytes(100)), "bad magic number"
    else:
        good = raw_write(tmp_path / "g.exr", {"RGB": img})
        data = open(good, "rb").read()
        p, pat = bad_file(tmp_path, "t.exr", data[: len(data) // 2]), "cannot decode EXR"
    with pytest.raises(shbake.InputError, match=pat) as e:
        read_exr(p)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(p))


def test_not_2_to_1_is_refused(tmp_path, rng):
    p = raw_write(tmp_path / "sq.exr", {"RGB": rng.uniform(0, 1, (8, 8, 3)).astype(np.float32)})
    with pytest.raises(shbake.InputError, match=r"2:1 .* got 8x8; shbake does not resample"):
        shbake.bake(p, layout="latlong")
    assert read_exr(p).pixels.shape == (8, 8, 3)  # the file reader itself takes any shape


def test_no_rgb_channels_lists_what_there_is(tmp_path, img):
    p = raw_write(tmp_path / "z.exr", {"Z": img[..., 0], "A": img[..., 1]})
    with pytest.raises(shbake.InputError, match=r"no plain R,G,B or Y channels; has A, Z$"):
        read_exr(p)


def test_layered_exr_lists_layers_and_layer_picks_one(tmp_path, img):
    chans = {f"{layer}.{c}": img[..., i] * (k + 1) for k, layer in enumerate(("diffuse", "spec"))
             for i, c in enumerate("RGB")}
    p = raw_write(tmp_path / "l.exr", chans)
    with pytest.raises(shbake.InputError,
                       match=r"no plain R,G,B or Y channels; layers: diffuse, spec \(pick one with layer=NAME\)"):
        read_exr(p)
    assert np.array_equal(read_exr(p, layer="diffuse").pixels, img)  # R, G, B in order
    assert np.array_equal(read_exr(p, layer="spec").pixels, 2 * img)
    with pytest.raises(shbake.InputError, match=r"no layer 'nope' \(layers: diffuse, spec\)"):
        read_exr(p, layer="nope")


def test_multipart_refused(tmp_path, img):
    import OpenEXR

    parts = [OpenEXR.Part({}, {"RGB": np.ascontiguousarray(img)}) for _ in range(2)]
    with OpenEXR.File(parts) as f:
        f.write(str(tmp_path / "m.exr"))
    with pytest.raises(shbake.InputError, match=r"multi-part EXR \(2 parts\)"):
        read_exr(tmp_path / "m.exr")


def test_huge_header_refused_before_allocating(tmp_path, img):
    import resource

    p = _huge_header_file(tmp_path, img, 1_000_000, 500_000)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(shbake.InputError, match=r"1000000x500000 = 500000000000 pixels is over the "
                                                r"limit of 134217728 \(raise max_pixels= or"):
        read_exr(p)
    grown_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    assert grown_kib < 50_000  # nothing near 6 TB (or even 50 MB) was allocated


def test_pixel_limit_is_configurable(tmp_path, img, monkeypatch):
    p = raw_write(tmp_path / "ok.exr", {"RGB": img})  # 12x6 = 72 pixels
    with pytest.raises(shbake.InputError, match=r"72 pixels is over the limit of 50"):
        read_exr(p, max_pixels=50)
    before = shbake.settings.current()
    try:
        shbake.configure(max_pixels=60)  # the explicit setting (--max-pixels)
        with pytest.raises(shbake.InputError, match=r"over the limit of 60"):
            read_exr(p)
        shbake.configure(max_pixels=100)
        assert read_exr(p).pixels.shape == (6, 12, 3)
    finally:
        shbake.configure(before)
    monkeypatch.setenv("SHBAKE_MAX_PIXELS", "60")  # the environment is where settings start
    assert shbake.settings.from_environment().max_pixels == 60


def test_nan_pixels_refused_with_location(img):
    img[2, 5, 1] = np.nan
    img[4, 1, 0] = np.inf
    with pytest.raises(shbake.InputError, match=r"2 non-finite .* first at row 2, column 5"):
        shbake.bake(img)


def test_write_into_missing_folder(tmp_path, img):
    write_exr(tmp_path / "no" / "x.exr", img)  # missing folders are made (shbake.atomic)
    assert os.listdir(tmp_path / "no") == ["x.exr"]
    (tmp_path / "file").write_text("")
    with pytest.raises(shbake.OutputError, match="is not a folder"):
        write_exr(tmp_path / "file" / "sub" / "x.exr", img)

"""Hostile input (issue 15): EXR variants Mitsuba reads that shbake must read the same way (or
refuse by name), extreme finite pixels, malformed coefficient JSON, a deep-frozen result, and
property-based fuzzing (Hypothesis, fixed seed, bounded examples: the profile in conftest)."""

import dataclasses
import json
import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import shbake
from shbake import images
from shbake.cli import report
from tests.helpers import PROCESS_TIMEOUT, run_cli, write_exr

# ---------------------------------------------------------------- EXR variants vs mi.Bitmap


def _yc(rgb, weights):
    """Y, RY, BY of RGB as OpenEXR's RGBtoYCA writes them (Y = w·RGB, RY = (R − Y)/Y, ...)."""
    y = (rgb @ np.asarray(weights)).astype(np.float32)
    return y, ((rgb[..., 0] - y) / y).astype(np.float32), ((rgb[..., 2] - y) / y).astype(np.float32)


@pytest.mark.parametrize("chroma", [None, (0.7347, 0.2653, 0.0, 1.0, 0.0001, -0.077, 0.32168, 0.33767)])
def test_luminance_chroma_exr_reads_as_mitsuba_reads_it(tmp_path, rng, mi, chroma):
    """Y/RY/BY files were read as grey (only Y); Mitsuba converts them to colour through
    OpenEXR's RGBA interface.  Reference: mi.Bitmap of the same file.  Tolerance 1e-6 of the
    image's peak: both compute in float32, and the AP0 → Rec.709 matrix (entries up to 1.7)
    cancels, so the error is absolute (measured 1.8e-7 of the peak, 5.7e-7 absolute for AP0)."""
    rgb = rng.uniform(0.05, 3.0, (16, 32, 3)).astype(np.float32)
    rgb[3, 4] = [0.7, 0.7, 0.7]  # a grey texel: RY = BY = 0 takes OpenEXR's grey branch
    # OpenEXR's writer and reader both use computeYw: the Y row of RGBtoXYZ of the file's
    # primaries (Rec.709: 0.212639, 0.715169, 0.072192, not the rounded BT.709 weights)
    w = shbake.color.rgb_to_xyz(chroma or shbake.color.REC709)[1]
    w = w / w.sum()
    y, ry, by = _yc(rgb, w)
    header = {} if chroma is None else {"chromaticities": chroma}
    path = write_exr(tmp_path / "yc.exr", {"Y": y, "RY": ry, "BY": by}, header)
    ours = images.read_image(path)
    theirs = np.array(mi.Bitmap(path), dtype=np.float32)[..., :3]
    assert ours.source.channels == "Y,RY,BY"
    np.testing.assert_allclose(ours.pixels, theirs, rtol=0, atol=1e-6 * np.abs(theirs).max())
    if chroma is None:  # and it is the colour that was written, not grey
        np.testing.assert_allclose(ours.pixels, rgb, rtol=1e-5)


def _patch(path, old: bytes, new: bytes) -> None:
    data = open(path, "rb").read()
    assert data.count(old) == 1, "the header bytes to patch must occur once"
    open(path, "wb").write(data.replace(old, new))


def test_subsampled_chroma_and_deep_files_are_refused_by_name(tmp_path):
    """The binding cannot write either, so the headers are patched: a channel list entry is
    name, pixel type (int32), pLinear + 3 reserved bytes, xSampling, ySampling (int32); the version
    field's bit 11 marks deep data (OpenEXR file layout)."""
    y = np.ones((8, 16), np.float32)
    sub = write_exr(tmp_path / "sub.exr", {"Y": y, "RY": 0 * y, "BY": 0 * y},
                    {"compression": __import__("OpenEXR").NO_COMPRESSION})
    for name in (b"RY", b"BY"):
        one = struct.pack("<ii", 1, 1)
        data = open(sub, "rb").read()
        i = data.index(name + b"\x00") + len(name) + 1 + 8
        assert data[i:i + 8] == one
        open(sub, "wb").write(data[:i] + struct.pack("<ii", 2, 2) + data[i + 8:])
    r = run_cli("bake", sub, "-o", str(tmp_path / "s.json"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "sub.exr: channels" in r.stderr and "BY, RY" in r.stderr.replace("RY, BY", "BY, RY")
    assert "subsampled" in r.stderr

    deep = write_exr(tmp_path / "deep.exr", {"RGB": np.ones((8, 16, 3), np.float32)})
    _patch(deep, b"type\x00string\x00" + struct.pack("<i", 13) + b"scanlineimage",
           b"type\x00string\x00" + struct.pack("<i", 12) + b"deepscanline")
    data = bytearray(open(deep, "rb").read())
    data[4:8] = struct.pack("<I", struct.unpack("<I", data[4:8])[0] | 0x800)
    open(deep, "wb").write(bytes(data))
    r = run_cli("bake", deep, "-o", str(tmp_path / "d.json"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "deep.exr: deep EXR" in r.stderr and "flatten" in r.stderr
    assert not (tmp_path / "d.json").exists()


def test_mixed_half_and_float_channels_read_as_mitsuba_reads_them(tmp_path, rng, mi):
    """R, B float32 and G half: the binding cannot coalesce them (it raised); Mitsuba reads each
    in its type.  Exact: the same values converted the same way."""
    rgb = rng.uniform(0, 4, (8, 16, 3)).astype(np.float32)
    path = write_exr(tmp_path / "mixed.exr", {"R": rgb[..., 0], "G": rgb[..., 1].astype(np.float16),
                                              "B": rgb[..., 2]})
    ours = images.read_image(path).pixels
    np.testing.assert_array_equal(ours, np.array(mi.Bitmap(path), dtype=np.float32)[..., :3])
    assert not np.array_equal(ours[..., 1], rgb[..., 1])  # G really went through half


def test_largest_finite_pixels_do_not_overflow(tmp_path):
    """A map of ±3e38 (float32 max 3.4e38): the sums are float64, so L00 = 3e38 · √(4π) (the
    integral of a constant; tolerance 1e-6 relative: the quadrature of a constant is exact to
    rounding) and every figure written is finite, strict JSON."""
    img = np.full((16, 32, 3), 3e38, np.float32)
    path = write_exr(tmp_path / "max.exr", {"RGB": img})
    out = tmp_path / "max.json"
    r = run_cli("bake", path, "-o", str(out))
    assert r.returncode == 0, r.stderr
    text = out.read_text()
    data = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    np.testing.assert_allclose(data["radiance"][0], 3e38 * np.sqrt(4 * np.pi), rtol=1e-6)
    assert np.isfinite(data["irradiance"]).all()

# ---------------------------------------------------------------- coefficient JSON


def _valid(tmp_path):
    sh = shbake.SH(radiance=np.arange(27, dtype=float).reshape(9, 3) / 27)
    path = tmp_path / "ok.json"
    shbake.jsonio.write_json(sh, path)
    return json.loads(path.read_text())


BAD_JSON = {
    "source is a list": (lambda d: d.update(source=[1, 2]), "'source' must be an object"),
    "layout a number": (lambda d: d.update(source={"layout": 3}), "'source.layout' must be a string"),
    "rotation not 3x3": (lambda d: d.update(source={"rotation": [1, 0, 0]}), "'source.rotation'"),
    "rotation a mirror": (lambda d: d.update(source={"rotation": [[-1, 0, 0], [0, 1, 0], [0, 0, 1]]}),
                          "'source.rotation'"),
    "diagnostics empty": (lambda d: d.update(diagnostics={}), "'diagnostics.min_irradiance' is missing"),
    "diagnostics a list": (lambda d: d.update(diagnostics=[]), "'diagnostics' must be an object"),
    "min_direction not unit": (lambda d: d.update(diagnostics={
        "min_irradiance": [0, 0, 0], "min_direction": [[2, 0, 0]] * 3, "negative_fraction": [0, 0, 0]}),
        "'diagnostics.min_direction' must hold unit vectors"),
    "boolean coefficient": (lambda d: d["radiance"][0].__setitem__(0, True), "'radiance' must be"),
    "negative std_error": (lambda d: d.update(std_error=[[-1, 0, 0]] * 9), "'std_error' has negative"),
    "nested 40 deep": (lambda d: d.update(source={"x": json.loads("[" * 40 + "]" * 40)}),
                       "nested deeper than 32"),
}


@pytest.mark.parametrize("case", sorted(BAD_JSON))
def test_malformed_coefficient_json_names_file_and_field(tmp_path, case):
    """Each used to crash (TypeError, KeyError) or pass into a command; now exit 2, one line."""
    data = _valid(tmp_path)
    edit, message = BAD_JSON[case]
    edit(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    r = run_cli("rotate", str(path), "--euler-zyz", "0,90,0", "-o", str(tmp_path / "r.json"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert f"{path}: " in r.stderr and message in r.stderr, r.stderr
    assert not (tmp_path / "r.json").exists()


def test_json_nested_100000_deep_is_one_line(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100000 + "]" * 100000)
    r = run_cli("info", str(path))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "nested too deep" in r.stderr, r.stderr


def test_result_is_deep_frozen():
    """source/diagnostics were read-only only at the top: a nested list could be changed and
    changed what the result wrote."""
    sh = shbake.SH(radiance=np.ones((4, 3)), source={"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
                                                       "meta": {"k": [1, 2]}})
    with pytest.raises(TypeError):
        sh.source.extra["meta"]["k"] = 3
    with pytest.raises(TypeError):
        sh.source.rotation[0][0] = 5
    with pytest.raises(dataclasses.FrozenInstanceError):
        sh.source.layout = "hcross"
    with pytest.raises(ValueError):
        sh.radiance[0, 0] = 2
    before = shbake.jsonio.dumps(sh)
    assert json.loads(before)["source"]["meta"] == {"k": [1, 2]}
    assert shbake.jsonio.dumps(sh.rotated(np.eye(3))) != "" and shbake.jsonio.dumps(sh) == before

# ---------------------------------------------------------------- property-based fuzzing

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=4),
    max_leaves=20)
FIELDS = ("format", "l_max", "basis", "order", "frame", "radiance", "std_error", "source",
          "diagnostics")


@settings(max_examples=150)
@given(field=st.sampled_from(FIELDS), value=JSON_VALUES, sub=st.sampled_from(
    [None, "layout", "rotation", "path", "min_irradiance", "min_direction", "window", "truncation_rel_rmse"]))
def test_fuzzed_coefficient_json_reads_or_raises_input_error(field, value, sub):
    """Any JSON value in any field (or in a source/diagnostics sub-field): a valid SH that can be
    written and read back, or an InputError; never another exception."""
    sh = shbake.SH(radiance=np.ones((9, 3)), diagnostics={
        "min_irradiance": [0.1] * 3, "min_direction": [[0, 1, 0]] * 3, "negative_fraction": [0] * 3})
    data = json.loads(shbake.jsonio.dumps(sh))
    if sub is not None and field in ("source", "diagnostics"):
        data[field][sub] = value
    else:
        data[field] = value
    try:
        got = shbake.jsonio.from_dict(data, "fuzz.json")
    except shbake.InputError as e:
        assert str(e).startswith("fuzz.json: ") and "\n" not in str(e)
        return
    back = shbake.jsonio.from_dict(json.loads(shbake.jsonio.dumps(got)), "again")
    np.testing.assert_array_equal(back.radiance, got.radiance)
    report.info_text(got, "fuzz.json")
    got.rotated(np.eye(3))


@settings(max_examples=40)
@given(values=st.lists(st.floats(width=32, allow_nan=False, allow_infinity=False), min_size=1, max_size=24))
def test_fuzzed_finite_pixels_bake_to_finite_coefficients(values):
    """Any finite float32 pixels (extremes, subnormals, signed zeros): finite coefficients, or a
    one-line InputError; never an overflow or a crash."""
    img = np.resize(np.array(values, np.float32), (8 * 16 * 3,)).reshape(8, 16, 3)
    sh = shbake.bake(img, l_max=2, clamp_negative=True)
    assert np.isfinite(sh.radiance).all()
    json.loads(shbake.jsonio.dumps(sh), parse_constant=lambda c: pytest.fail(c))


@settings(max_examples=60)
@given(pos=st.integers(0, 400), byte=st.integers(0, 255))
def test_fuzzed_exr_headers_decode_or_raise_input_error(tmp_path_factory, pos, byte):
    """One byte of an EXR's header replaced: it decodes, or an InputError names the file."""
    base = tmp_path_factory.getbasetemp() / "fuzz_base.exr"
    if not base.exists():
        write_exr(base, {"RGB": np.linspace(0, 2, 8 * 16 * 3, dtype=np.float32).reshape(8, 16, 3)})
    data = bytearray(base.read_bytes())
    pos %= min(len(data), 400)
    data[pos] = byte
    path = tmp_path_factory.mktemp("fz") / "f.exr"
    path.write_bytes(bytes(data))
    try:
        img = images.read_image(path)
    except shbake.InputError as e:
        assert str(e).startswith(f"{path}: ") and "\n" not in str(e)
        return
    assert img.pixels.dtype == np.float32 and img.pixels.ndim == 3

# ---------------------------------------------------------------- limits before work

LIMITS = {
    "convert --size": (["convert", "{one}", "--to", "hcross", "--size", "20000", "-o", "{out}/c.exr"],
                       "--size 20000: a hcross map of 6x20000x20000 = 2,400,000,000 pixels"),
    "bake --irradiance-map --size": (["bake", "{one}", "-o", "{out}/x.json", "--irradiance-map",
                                      "{out}/i.exr", "--size", "100000x50000"],
                                     "--size 100000x50000: an irradiance map = 5,000,000,000 pixels"),
    "compare --size": (["compare", "-o", "{out}/rep", "--size", "100000"],
                       "--size 100000, --passes 8: 8 renders of 100000x100000"),
    "grid --res": (["grid", "{scene}", "--bbox", "0,0,0,1,1,1", "--res", "1000,1000,1000", "-o",
                    "{out}/g.npz"], "--res 1000,1000,1000: 1,000,000,000 probes"),
    "probe --height": (["probe", "{scene}", "--at", "0,0,0", "--height", "100000", "-o", "{out}/p.json"],
                       "--height 100000, --spp 256, --batches 16: one capture map of 200000x100000"),
}


@pytest.mark.parametrize("case", sorted(LIMITS))
def test_size_options_are_checked_against_the_limit_before_work(tmp_path, case):
    """Each of these allocated until it failed; now one line, exit 2, nothing written, in well
    under the time any allocation would take (the run is killed after 60 s by run_cli)."""
    from shbake.render import scenes_dir

    one = write_exr(tmp_path / "one.exr", {"RGB": np.ones((8, 16, 3), np.float32)})
    out = tmp_path / "out"
    out.mkdir()
    argv, message = LIMITS[case]
    argv = [a.format(one=one, out=out, scene=f"{scenes_dir()}/cbox.xml") for a in argv]
    r = run_cli(*argv)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert message in r.stderr and "--max-pixels" in r.stderr, r.stderr
    assert list(out.iterdir()) == []
    # the limit is overridable: the same size under a raised limit gets past the check
    if case == "convert --size":
        r = run_cli(*argv[:4], "--size", "64", "--max-pixels", str(6 * 64 * 64), "-o",
                    str(out / "c.exr"))
        assert r.returncode == 0, r.stderr
        r = run_cli(*argv[:4], "--size", "64", "--max-pixels", str(6 * 64 * 64 - 1), "-o",
                    str(out / "c2.exr"))
        assert r.returncode == 2 and "over the limit of 24,575" in r.stderr


def test_probe_of_a_scene_without_an_integrator_is_refused(tmp_path):
    scene = tmp_path / "noint.xml"
    scene.write_text('<scene version="3.0.0"><emitter type="constant"/></scene>')
    r = run_cli("probe", scene, "--at", "0,0,0", "--spp", "32", "--height", "8")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "noint.xml: the scene has no <integrator> element" in r.stderr

# ---------------------------------------------------------------- write errors, sets, batches


def _limited(limit_bytes: int):
    """preexec_fn: files may grow to ``limit_bytes`` (RLIMIT_FSIZE), and a write past it fails
    with EFBIG instead of killing the process (SIGXFSZ ignored): a full disk, reproducibly."""
    import resource
    import signal

    def apply():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
    return apply


@pytest.mark.parametrize("command", ["bake", "convert"])
def test_a_failed_write_is_one_line_and_the_old_output_stays(tmp_path, command):
    """ENOSPC and its kin while writing JSON or EXR: exit 2, the output named, the old file
    byte for byte, no temporary left (the JSON is ~3 kB, the EXR ~20 kB; the limit is 1 kB)."""
    import os
    import subprocess
    import sys

    from tests.helpers import ROOT, sun_map

    src = write_exr(tmp_path / "sky.exr", {"RGB": sun_map(32)})
    out = tmp_path / ("out.json" if command == "bake" else "out.exr")
    out.write_bytes(b"old output")
    argv = ["bake", src, "-o", out] if command == "bake" else \
        ["convert", src, "--to", "latlong", "--size", "64", "-o", out]
    # a process: the file-size limit (RLIMIT_FSIZE) would hit pytest's own writes here
    r = subprocess.run([sys.executable, os.path.join(ROOT, "cli.py"), *map(str, argv)],
                       capture_output=True, text=True, timeout=PROCESS_TIMEOUT, preexec_fn=_limited(1024))
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert f"{out}: cannot write" in r.stderr, r.stderr
    assert out.read_bytes() == b"old output"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["sky.exr", out.name])


def test_compare_report_is_committed_as_a_set(tmp_path, monkeypatch):
    """The five files were written one by one: a failure on the fourth left a mixed old/new
    report.  Now the sheet failing (a full disk, simulated) leaves every old file as it was."""
    import errno

    from shbake import compare as cmp, sheet

    folder = tmp_path / "rep"
    folder.mkdir()
    names = ("groundtruth.exr", "sh.exr", "error.exr", "sheet.png", "metrics.json")
    for n in names:
        (folder / n).write_bytes(b"old " + n.encode())
    img = np.ones((8, 8, 3), np.float32)
    rep = cmp.Report(groundtruth=img, sh=img, error=0 * img, coverage=np.ones((8, 8)),
                     mask=np.ones((8, 8), bool),
                     metrics={"noise_rel_rmse": 0.01, "rel_rmse": 0.02, "excess_rel_rmse": 0.017,
                              "predicted_truncation_rel_rmse": 0.015, "l_max": 2, "spp": 16,
                              "predicted_truncation_rel_rmse_sphere": 0.02, "passes": 2,
                              "size": 8, "pixels": 64})

    def full(path, image):  # the fourth file's write fails as a full disk does
        with open(path, "wb") as fh:
            fh.write(b"partial")
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(sheet, "write_png", full)
    with pytest.raises(shbake.OutputError, match="cannot write .No space left on device"):
        cmp.write_report(rep, folder)
    assert {n: (folder / n).read_bytes() for n in names} == {n: b"old " + n.encode() for n in names}
    assert sorted(p.name for p in folder.iterdir()) == sorted(names)
    monkeypatch.undo()
    cmp.write_report(rep, folder)  # and a write that succeeds replaces all five
    assert all((folder / n).read_bytes() != b"old " + n.encode() for n in names)


def test_a_batch_lists_a_failure_of_any_kind_and_goes_on(tmp_path, monkeypatch):
    """An unexpected exception in one file (here: a bug simulated in the projection) used to
    abort the batch; it is listed as an internal error and the other files are baked."""
    from shbake import baking, batch

    good = write_exr(tmp_path / "good.exr", {"RGB": np.ones((8, 16, 3), np.float32)})
    bad = write_exr(tmp_path / "bad.exr", {"RGB": np.full((8, 16, 3), 2, np.float32)})
    real = baking.bake

    def flaky(path, **kw):
        if str(path).endswith("bad.exr"):
            raise ZeroDivisionError("simulated")
        return real(path, **kw)
    monkeypatch.setattr(baking, "bake", flaky)
    res = batch.bake_many([bad, good], tmp_path / "out")
    assert [r.ok for r in res] == [False, True]
    assert res[0].error == f"{bad}: internal error (ZeroDivisionError: simulated); please report it"
    assert (tmp_path / "out" / "good.json").exists() and not (tmp_path / "out" / "bad.json").exists()
    with pytest.raises(shbake.UsageError):
        batch.bake_many([good], tmp_path / "never", jobs=0)
    assert not (tmp_path / "never").exists()  # refused before the folder was made


MESSAGES = {
    # each named an API function (axis_angle()) or took a meaningless threshold
    "zero axis": (["rotate", "{json}", "--axis", "0,0,0", "--angle", "30", "-o", "{out}"],
                  "--axis/--angle: axis must be a non-zero 3-vector, got [0.0, 0.0, 0.0]"),
    "infinite angle": (["rotate", "{json}", "--axis", "1,0,0", "--angle", "1e400", "-o", "{out}"],
                       "--axis/--angle: angle must be finite, got inf"),
    "negative tol": (["diff", "{exr}", "{exr}", "--tol", "-1"],
                     "--tol for --metric rel-rmse must be >= 0 (an error never is negative), got -1"),
    "nan tol": (["diff", "{exr}", "{exr}", "--metric", "psnr", "--tol", "nan"],
                "--tol must be finite, got 'nan'"),
}


@pytest.mark.parametrize("case", sorted(MESSAGES))
def test_messages_name_the_option(tmp_path, case):
    exr = write_exr(tmp_path / "one.exr", {"RGB": np.ones((8, 16, 3), np.float32)})
    js = tmp_path / "one.json"
    shbake.jsonio.write_json(shbake.SH(radiance=np.ones((9, 3))), js)
    argv, message = MESSAGES[case]
    r = run_cli(*[a.format(json=js, exr=exr, out=tmp_path / "r.json") for a in argv])
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert message in r.stderr and "()" not in r.stderr, r.stderr
    assert not (tmp_path / "r.json").exists()


def _batch_with_old_outputs(tmp_path, n: int) -> tuple:
    """n flat maps m0..m{n-1} (map k has the value k + 1) and an output folder that already
    holds an old JSON ("old") for each: (the maps, the folder)."""
    maps = [write_exr(tmp_path / f"m{k}.exr", {"RGB": np.full((8, 16, 3), k + 1, np.float32)})
            for k in range(n)]
    out = tmp_path / "out"
    out.mkdir()
    for k in range(n):
        (out / f"m{k}.json").write_text("old")
    return maps, out


def test_a_batch_is_committed_as_a_set(tmp_path, monkeypatch):
    """An interrupt in the middle of a batch (after the first map was baked) leaves every old
    JSON as it was and no staged file; a batch that completes replaces the baked ones and
    leaves a failed map's old JSON alone."""
    from shbake import baking, batch

    maps, out = _batch_with_old_outputs(tmp_path, 3)
    real, calls = baking.bake, []

    def interrupted(path, **kw):
        calls.append(path)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(path, **kw)
    monkeypatch.setattr(baking, "bake", interrupted)
    with pytest.raises(KeyboardInterrupt):
        batch.bake_many(maps, out)
    assert sorted(p.name for p in out.iterdir()) == ["m0.json", "m1.json", "m2.json"]
    assert all((out / f"m{k}.json").read_text() == "old" for k in range(3))

    def one_bad(path, **kw):
        if str(path).endswith("m1.exr"):
            raise shbake.InputError(f"{path}: bad")
        return real(path, **kw)
    monkeypatch.setattr(baking, "bake", one_bad)
    res = batch.bake_many(maps, out)
    assert [r.ok for r in res] == [True, False, True]
    assert sorted(p.name for p in out.iterdir()) == ["m0.json", "m1.json", "m2.json"]
    assert (out / "m1.json").read_text() == "old"
    assert json.loads((out / "m2.json").read_text())["radiance"][0][0] == pytest.approx(3 * np.sqrt(4 * np.pi))


def test_a_batch_write_that_fails_names_the_output_and_leaves_the_old_set(tmp_path):
    """A full disk (simulated: files may not grow past 1 kB, a JSON is ~3 kB) while a batch
    writes its staged JSON files: each map is a failed outcome naming its output (not the
    temporary file), every old JSON stays byte for byte and no staged file is left."""
    import os
    import subprocess
    import sys

    from tests.helpers import ROOT

    maps, out = _batch_with_old_outputs(tmp_path, 2)
    code = ("import sys; from shbake.batch import bake_many\n"
            "for r in bake_many(sys.argv[2:], sys.argv[1]): print(r.ok, r.error)")
    # a process: the file-size limit (RLIMIT_FSIZE) would hit pytest's own writes here
    r = subprocess.run([sys.executable, "-c", code, str(out), *map(str, maps)], cwd=ROOT,
                       capture_output=True, text=True, timeout=PROCESS_TIMEOUT, preexec_fn=_limited(1024))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 2, r.stdout
    for k, line in enumerate(lines):
        assert line.startswith(f"False {out / f'm{k}.json'}: cannot write ("), line
        assert ".tmp" not in line, line
    assert sorted(os.listdir(out)) == ["m0.json", "m1.json"]
    assert all((out / f"m{k}.json").read_text() == "old" for k in range(2))


def test_decoding_damaged_exrs_prints_nothing_and_redirects_nothing(tmp_path, rng, capfd,
                                                                     monkeypatch):
    """The decoder used to swap the process's fds 1/2 for a temporary file while OpenEXR ran
    (another thread of a host program lost its output).  Now nothing is redirected (os.dup2 is
    made to fail) and the damage OpenEXR's C library prints about (truncation, a bad offset
    table or chunk leader) is found from the file layout first, so 120 damaged files (bytes
    flipped anywhere, truncations at any length, ZIP and uncompressed) print nothing on fd 1
    or 2: each decodes or raises one InputError line."""
    import os

    import OpenEXR

    import types

    def no_dup2(*a):
        raise AssertionError("os.dup2 called: a library must not redirect file descriptors")
    # the decoder's own view of os (patching os itself would break pytest's fd capture)
    for mod in (shbake.exr, images):
        monkeypatch.setattr(mod, "os", types.SimpleNamespace(**{**vars(os), "dup2": no_dup2}))
    img = rng.uniform(0, 2, (64, 32, 3)).astype(np.float32)
    bases = [open(write_exr(tmp_path / f"b{c}.exr", {"RGB": img}, {"compression": c}), "rb").read()
             for c in (OpenEXR.ZIP_COMPRESSION, OpenEXR.NO_COMPRESSION)]
    outcomes = {"decoded": 0, "refused": 0}
    for k in range(120):
        data = bytearray(bases[k % 2])
        if k % 3 == 0:
            data = data[: int(rng.integers(8, len(data)))]
        else:
            for pos in rng.integers(300, len(data), size=4):  # past most of the header
                data[pos] = int(rng.integers(0, 256))
        path = tmp_path / f"d{k}.exr"
        path.write_bytes(bytes(data))
        try:
            images.read_image(path)
            outcomes["decoded"] += 1
        except shbake.InputError as e:
            assert str(e).startswith(f"{path}: ") and "\n" not in str(e)
            outcomes["refused"] += 1
    out, err = capfd.readouterr()
    assert out == "" and err == "", (out[:300], err[:300])
    assert outcomes["refused"] >= 40 and outcomes["decoded"] >= 10, outcomes  # both paths ran


def test_absurd_chromaticities_and_lambdas_are_handled_in_the_users_terms(tmp_path):
    """A white point at x = 1e30 baked a map into garbage with negative pixels; sloan:1e308
    printed numpy's 'overflow encountered in multiply' as a shbake warning."""
    bad = write_exr(tmp_path / "cw.exr", {"RGB": np.ones((8, 16, 3), np.float32)},
                    {"chromaticities": (0.64, 0.33, 0.3, 0.6, 0.15, 0.06, 1e30, 0.3)})
    r = run_cli("bake", bad, "-o", tmp_path / "c.json")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "cw.exr: attribute 'chromaticities' has coordinates outside [-2, 2]" in r.stderr
    ok = write_exr(tmp_path / "one.exr", {"RGB": np.ones((8, 16, 3), np.float32)})
    r = run_cli("bake", ok, "-o", tmp_path / "w.json", "--window", "sloan:1e308")
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr
    w = json.loads((tmp_path / "w.json").read_text())["diagnostics"]["window"]["weights"]
    assert w == [1.0, 0.0, 0.0]  # the limit λ → ∞: only the constant band is left

"""glTF export: a complete file that the Khronos validator passes and Babylon's loader (the
extension's reference implementation) loads, whose irradiance and specular cube agree with each
other and with Babylon's own view of the source file; and GGX mips against brute force.

Bounds, from measurements:
* The loader's polynomial equals shbake's ``babylon`` export of the same coefficients to
  rounding (measured 4e-16): the file holds irradiance in the convention the loader expects.
* Mip 0 against Babylon's own cube of the file (EXRCubeTexture's panorama conversion): Babylon
  point-samples the nearest pixel, mip 0 averages each texel, so Babylon's 256² cube is averaged
  4×4 first: mean |difference| / mean 2.2% (the RGBD PNG quantization alone is 0.4%).  Faces
  mirrored left–right (the spec's "flipped about its vertical axis", read literally) are 161%
  off, flipped top–bottom 174%: the controls.
* GGX mips against a brute-force quadrature of the split-sum integral: at most 4e-4 measured
  (Hammersley sampling at 1024 samples a texel), bound 3e-3.
"""

import base64
import json
import math
import os
import shutil
import subprocess

import numpy as np
import pytest

import shbake
from shbake import conventions as cv
from shbake import export
from shbake.export import specular
from tests.helpers import PROCESS_TIMEOUT, ROOT, run_cli, sun_map

ENGINES = os.path.join(ROOT, "tests", "engines")
node_only = pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed")


def _node(script, *args):
    if not os.path.isdir(os.path.join(ENGINES, "node_modules", "@babylonjs")):
        pytest.fail("the engines' npm packages are missing: run `npm ci --prefix tests/engines`")
    # a process: the validator's and Babylon's own code, in node
    r = subprocess.run(["node", script, *map(str, args)], capture_output=True, text=True,
                       cwd=ENGINES, timeout=PROCESS_TIMEOUT)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def gltf(tmp_path_factory):
    d = tmp_path_factory.mktemp("gltf")
    src = d / "env.exr"
    shbake.write_exr(src, sun_map(256), compression="NO")  # uncompressed: Babylon's reader
    sh = shbake.bake(str(src))
    out = d / "env.gltf"
    out.write_text(export.export(sh, "gltf", specular_size=64))
    n = np.random.default_rng(5).normal(size=(100, 3))
    (d / "n.json").write_text(json.dumps((n / np.linalg.norm(n, axis=1, keepdims=True)).tolist()))
    return {"dir": d, "src": src, "sh": sh, "file": out, "doc": json.loads(out.read_text())}


def test_file_is_complete(gltf):
    doc = gltf["doc"]
    assert doc["asset"]["version"] == "2.0" and doc["extensionsUsed"] == ["EXT_lights_image_based"]
    assert doc["scenes"][doc["scene"]]["extensions"]["EXT_lights_image_based"]["light"] == 0
    light = doc["extensions"]["EXT_lights_image_based"]["lights"][0]
    assert light["specularImageSize"] == 64 and [len(m) for m in light["specularImages"]] == [6] * 3
    assert all(doc["images"][i]["uri"].startswith("data:image/png;base64,")
               for mip in light["specularImages"] for i in mip)


@pytest.mark.slow  # node: the Khronos validator
@node_only
def test_gltf_validator_reports_no_error(gltf):
    report = _node("gltf_validate.mjs", gltf["file"])
    issues = report["issues"]
    assert report["validatorVersion"] == "2.0.0-dev.3.10"
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]


def _decode_png(data: bytes) -> np.ndarray:
    import mitsuba as mi

    stream = mi.MemoryStream()
    stream.write(data)
    stream.seek(0)
    return np.array(mi.Bitmap(stream))


@pytest.mark.slow
@node_only
def test_babylon_loader_loads_it_and_everything_agrees(gltf):
    d, sh = gltf["dir"], gltf["sh"]
    loaded = _node("babylon_gltf.mjs", gltf["file"])
    assert loaded["environment"] == "shbake" and loaded["size"] == 64
    assert math.isclose(loaded["lodGenerationScale"], 2 / 6)  # (mips - 1) / log2(size)
    # 1. the loader's polynomial is shbake's babylon export of the same lighting
    m, _ = export.placement(sh, "gltf")
    ours = export.babylon_polynomial(export.nine(sh, m))
    assert max(np.abs(np.array(loaded["polynomial"][k]) - ours[k]).max() for k in ours) < 1e-9
    # 2. ... and it lines up with Babylon's own view of the source file (its nearest sampling)
    (d / "b.json").write_text(export.export(sh, "babylon"))
    view = _node("babylon_view.mjs", "equirect", gltf["src"], d / "b.json", d / "n.json", 256, "faces")
    e_view, e_ours = np.array(view["e_view_poly"]), np.array(view["e_ours_poly"])
    assert np.abs(e_ours - e_view).max() / np.abs(e_view).max() < 2e-2  # measured 1.5e-2
    # 3. mip 0, decoded as Babylon decodes RGBD, against Babylon's own cube of the file
    mip0 = np.stack([specular.from_rgbd(_decode_png(base64.b64decode(f))) for f in loaded["mips"][0]])
    # Babylon point-samples its 256² cube; averaged 4×4 it is a 64² cube of texel means, as
    # mip 0 is (measured 2.2%; mirrored left-right 161%, flipped top-bottom 174%)
    faces = np.array(view["faces"]).reshape(6, 64, 4, 64, 4, 3).mean(axis=(2, 4))
    diff = np.abs(mip0 - faces).mean() / faces.mean()
    mirrored = np.abs(mip0[:, :, ::-1] - faces).mean() / faces.mean()
    flipped = np.abs(mip0[:, ::-1] - faces).mean() / faces.mean()
    assert diff < 0.03 and min(mirrored, flipped) > 10 * diff, (diff, mirrored, flipped)
    # 4. the irradiance it carries agrees with its own specular mip 0 (Babylon's SH tool)
    for f, face in zip(cv.CUBE_FILES, mip0):
        shbake.write_exr(d / f"{f}.exr", face, compression="NO")
    cube = _node("babylon_view.mjs", "cube", *[d / f"{f}.exr" for f in cv.CUBE_FILES], d / "b.json", d / "n.json")
    e_spec, e_irr = np.array(cube["e_view_poly"]), np.array(cube["e_ours_poly"])
    assert np.abs(e_irr - e_spec).max() / np.abs(e_spec).max() < 1e-2


def _brute(env, r_world, alpha, w=1024):
    """The split-sum integral at direction r by quadrature over a (2w × w) lat-long grid."""
    g = cv.latlong_directions(2 * w, w).reshape(-1, 3)
    th = math.pi * np.arange(w) / (w - 1)
    dw = np.repeat(np.sin(th) * (math.pi / (w - 1)) * (math.pi / w), 2 * w)
    nl = np.maximum(g @ r_world, 0.0)
    h = g + r_world
    h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-12)
    nh = h @ r_world
    dist = alpha ** 2 / (math.pi * (nh ** 2 * (alpha ** 2 - 1) + 1) ** 2)
    wt = nl * dist * dw
    return (env.radiance(g) * wt[:, None]).sum(0) / wt.sum()


@pytest.mark.slow
def test_ggx_mips_against_brute_force(tmp_path):
    src = tmp_path / "s.exr"
    shbake.write_exr(src, sun_map(64))
    env = shbake.load(str(src))
    frame = np.diag([-1.0, 1.0, 1.0])
    mips = specular.prefilter(env, 64, frame)
    alphas = specular.mip_alphas(64)
    assert alphas[0] == 0 and alphas[-1] == 1.0 and [m.shape[1] for m in mips] == [64, 32, 16]
    dirs = np.array([[0.3, 0.8, 0.5], [-0.7, 0.1, 0.7], [-0.45, 0.62, -0.64]])  # the last: the sun
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    for i in (1, 2):
        n = 64 >> i
        face, sc, tc = cv.dir_to_cube(*dirs.T)
        for f, s, t in zip(face, sc, tc):
            col, row = min(n - 1, int((s + 1) / 2 * n)), min(n - 1, int((t + 1) / 2 * n))
            r = cv.cube_to_dir(f, cv.cube_texel_centres(n)[col], cv.cube_texel_centres(n)[row])
            want = _brute(env, frame.T @ r, alphas[i])
            got = mips[i][f, row, col]
            assert np.abs(got - want).max() < 3e-3 * want.max(), (i, f, got, want)


def test_export_gltf_cli(tmp_path):
    src = tmp_path / "env.exr"
    shbake.write_exr(src, sun_map(32))
    js = tmp_path / "env.json"
    assert run_cli("bake", src, "-o", js).returncode == 0
    out = tmp_path / "env.gltf"
    r = run_cli("export", js, "--to", "gltf", "-o", out, "--specular-size", "32")
    assert r.returncode == 0, r.stderr
    assert json.loads(out.read_text())["extensions"]["EXT_lights_image_based"]["lights"][0]["specularImageSize"] == 32
    r = run_cli("export", js, "--to", "gltf", "-o", tmp_path / "x.gltf", "--specular-size", "48")
    assert r.returncode == 2 and "--specular-size 48 must be a power of two in [32, 2048]" in r.stderr
    probe = tmp_path / "probe.json"
    shbake.write_json(shbake.SH(radiance=shbake.bake(sun_map(8)).radiance), probe)  # no source file
    r = run_cli("export", probe, "--to", "gltf", "-o", tmp_path / "y.gltf")
    assert r.returncode == 2 and "name no source file; give --map" in r.stderr and not (tmp_path / "y.gltf").exists()
    r = run_cli("export", probe, "--to", "gltf", "-o", tmp_path / "z.gltf", "--map", src,
                "--specular-size", "32")
    assert r.returncode == 0, r.stderr

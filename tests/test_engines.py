"""Exports in the engines' own code: three.js and Babylon from npm, run in node.

Each test bakes a map, exports it, and compares what the engine computes from the export with
what the engine computes from the *same source file* through its standard loader
(``tests/engines/*.mjs`` say which of the engine's functions run).  The bounds come from
measurements, each with the error's source shown by its fall with resolution:

* three.js, lat-long: its shader's ``equirectUv`` puts rows at (j + ½)/H where Mitsuba's envmap
  puts them on the poles, j/(H − 1): half a row of first-order offset, 1.8e-2, 9.0e-3, 4.4e-3
  of max E at H = 32, 64, 128.  World axes instead of three's view: 74% off at every size.
* three.js, cube faces: 3.2e-5 (its generator's per-pixel weights against exact texels).
* Babylon, lat-long: its panorama-to-cube conversion takes the nearest pixel
  (``Math.round(dx·W)``), 3.8e-2, 2.7e-2, 1.5e-2 at H = 64, 128, 256.
* Babylon, cube faces: 4.4e-5 (polynomial path), 5.3e-5 (harmonics path).

The node packages are pinned in ``tests/engines/package-lock.json`` and installed by
``.ci/run`` (``npm ci``).  These tests skip only where node itself is absent.
"""

import json
import os
import shutil
import subprocess

import numpy as np
import pytest

import shbake
from shbake import export
from tests.helpers import PROCESS_TIMEOUT, ROOT, interior, sun_map, sunny

ENGINES = os.path.join(ROOT, "tests", "engines")
pytestmark = pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed")


@pytest.fixture(scope="module")
def node():
    if not os.path.isdir(os.path.join(ENGINES, "node_modules", "three")):
        pytest.fail("the engines' npm packages are missing: run `npm ci --prefix tests/engines`")

    def run(script, *args):
        # a process: the engines' own code, in node
        r = subprocess.run(["node", script, *map(str, args)], capture_output=True, text=True,
                           cwd=ENGINES, timeout=PROCESS_TIMEOUT)
        assert r.returncode == 0, r.stderr[-3000:]
        return json.loads(r.stdout.strip().splitlines()[-1])
    return run


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A sky as an uncompressed lat-long EXR (Babylon's reader has no ZIP in node) and as six
    faces, the normals to compare at, and a writer for exports."""
    d = tmp_path_factory.mktemp("engines")
    n = np.random.default_rng(3).normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    (d / "n.json").write_text(json.dumps(n.tolist()))
    lat = {}
    for h in (32, 64, 128, 256):
        lat[h] = d / f"sky{h}.exr"
        shbake.write_exr(lat[h], sun_map(h), compression="NO")
    shbake.convert(lat[64], "faces", d / "faces", size=64)
    faces = [d / "faces" / f"{f}.exr" for f in shbake.conventions.CUBE_FILES]
    for f in faces:  # uncompressed too
        shbake.write_exr(f, shbake.read_exr(f).pixels, compression="NO")
    return {"dir": d, "lat": lat, "faces": faces, "normals": d / "n.json"}


def _write(files, sh, to, **kw):
    p = files["dir"] / f"{to}.json"
    p.write_text(export.export(sh, to, **kw))
    return p


def _err(got, want):
    got, want = np.asarray(got), np.asarray(want)
    return float(np.abs(got - want).max() / np.abs(want).max())


@pytest.mark.slow  # node: three.js, four runs
def test_threejs_latlong_lines_up_with_exrloader_and_equirect_mapping(node, files):
    errs = []
    for h in (32, 64, 128):
        sh = shbake.bake(str(files["lat"][h]))
        out = node("three_view.mjs", "equirect", files["lat"][h], _write(files, sh, "threejs"),
                   files["normals"])
        errs.append(_err(out["e_probe"], out["e_view"]))
        assert out["three"] == "187"
    assert errs[2] < 6e-3 and errs[0] > 1.7 * errs[1] > 2.9 * errs[2], errs  # first order
    world = node("three_view.mjs", "equirect", files["lat"][64],
                 _write(files, shbake.bake(str(files["lat"][64])), "threejs", frame="y-up"),
                 files["normals"])
    assert _err(world["e_probe"], world["e_view"]) > 0.5  # the finding: not aligned


@pytest.mark.slow  # node: three.js
def test_threejs_cube_faces_line_up_with_cubetextureloader(node, files):
    sh = shbake.bake([str(f) for f in files["faces"]], layout="faces")
    out = node("three_view.mjs", "cube", *files["faces"], _write(files, sh, "threejs"), files["normals"])
    assert _err(out["e_probe"], out["e_view"]) < 1e-4
    # the shader (shGetIrradianceAt, from three's shipped GLSL) agrees with getIrradianceAt
    assert _err(out["e_probe_shader"], out["e_probe"]) < 1e-12
    # and with shbake's own E(n): three.js applies the same kernel, to its 6 printed digits
    n = np.array(json.loads(files["normals"].read_text()))
    assert _err(out["e_probe_shader"], sh.irradiance_at(n @ export.placement(sh, "threejs")[0])) < 3e-5
    # the file ObjectLoader parsed holds exactly the exported coefficients
    data = json.loads((files["dir"] / "threejs.json").read_text())
    assert np.allclose(out["probe"], data["object"]["sh"], rtol=0, atol=0)


@pytest.mark.slow
def test_babylon_latlong_default_path_lines_up_with_exrcubetexture(node, files):
    errs = []
    for h in (64, 128, 256):
        sh = shbake.bake(str(files["lat"][h]))
        out = node("babylon_view.mjs", "equirect", files["lat"][h], _write(files, sh, "babylon"),
                   files["normals"], 2 * h)
        errs.append(_err(out["e_ours_poly"], out["e_view_poly"]))
        assert _err(out["e_ours_sh"], out["e_view_sh"]) < 1.3 * errs[-1] + 1e-3  # the SH path
        assert out["babylon"].startswith("9.")
    assert errs[2] < 2e-2 and errs[0] > errs[1] > errs[2], errs  # Babylon's nearest sampling


@pytest.mark.slow  # node: Babylon, two runs
def test_babylon_cube_faces_both_paths(node, files):
    sh = shbake.bake([str(f) for f in files["faces"]], layout="faces")
    out = node("babylon_view.mjs", "cube", *files["faces"], _write(files, sh, "babylon"), files["normals"])
    assert _err(out["e_ours_poly"], out["e_view_poly"]) < 1e-4
    assert _err(out["e_ours_sh"], out["e_view_sh"]) < 1e-4
    # the control: the old default frame (y-up-left: z mirrored) is far off in Babylon
    ctl = node("babylon_view.mjs", "cube", *files["faces"],
               _write(files, sh, "babylon", frame="y-up-left"), files["normals"])
    assert _err(ctl["e_ours_poly"], ctl["e_view_poly"]) > 0.1


def test_export_notes_say_the_frame(tmp_path):
    from tests.helpers import run_cli, write_exr

    src = write_exr(tmp_path / "env.exr", {"RGB": sun_map(16)})
    js = tmp_path / "env.json"
    shbake.write_json(shbake.bake(src), js)
    r = run_cli("export", js, "--to", "threejs", "-o", tmp_path / "p.json")
    assert r.returncode == 0 and "lined up with three.js (EXRLoader" in r.stderr
    r = run_cli("export", js, "--to", "threejs", "--frame", "y-up", "--mirror", "x", "-o",
                tmp_path / "q.json")
    assert r.returncode == 0 and "world axes, frame y-up, mirrored in x" in r.stderr
    r = run_cli("export", src, "--to", "threejs", "-o", tmp_path / "r.json")
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "env.exr: is an image, not coefficients: bake it first (shbake bake" in r.stderr
    assert "export: export:" not in r.stderr and not (tmp_path / "r.json").exists()


@pytest.mark.skipif(shutil.which("glslangValidator") is None,
                    reason="glslangValidator is not installed (Debian: glslang-tools; .ci/run installs it)")
@pytest.mark.parametrize("target", ["glsl", "hlsl"])
def test_shaders_compile_with_glslang(tmp_path, target):
    """The GLSL snippet in a GLSL 4.50 fragment shader and the HLSL one through glslang's HLSL
    front end, both to SPIR-V, a directional light's term included; a shader with an error fails
    the same command (the control)."""
    sh = shbake.bake(sunny(32)[0], lights=1)  # with its sun: the light's added term compiles too
    text = export.export(sh, target)
    assert len(sh.lights) == 1 and "max(dot(n, " in text
    if target == "glsl":
        src = tmp_path / "t.frag"
        src.write_text("#version 450\n" + text + "layout(location = 0) in vec3 v_normal;\n"
                       "layout(location = 0) out vec4 o_color;\n"
                       "void main() { o_color = vec4(shbake_irradiance(normalize(v_normal)), 1.0); }\n")
        cmd = ["glslangValidator", "-V", "-S", "frag"]
    else:
        src = tmp_path / "t.hlsl"
        src.write_text(text + "float4 main(float3 n : TEXCOORD0) : SV_Target "
                              "{ return float4(shbake_irradiance(normalize(n)), 1.0); }\n")
        cmd = ["glslangValidator", "-D", "-V", "-e", "main", "-S", "frag"]
    # a process: Khronos's compiler
    r = subprocess.run(cmd + [str(src), "-o", str(tmp_path / "t.spv")], capture_output=True, text=True,
                       timeout=PROCESS_TIMEOUT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "t.spv").stat().st_size > 0
    src.write_text(src.read_text().replace("n.x", "n.q", 1))  # a swizzle out of range
    assert subprocess.run(cmd + [str(src), "-o", str(tmp_path / "u.spv")], capture_output=True,
                          timeout=PROCESS_TIMEOUT).returncode != 0


@pytest.mark.slow
def test_radiance_hdr_files_line_up_in_three_and_babylon(node, files):
    """The same sky as a Radiance .hdr (shbake's RGBE writer), through RGBELoader and
    HDRCubeTexture: the same alignment and the same first-order sampling errors as EXR
    (measured three.js 6.4e-3, 3.6e-3 and Babylon 3.8e-2, 2.0e-2 at H = 64, 128)."""
    three, babylon = [], []
    for h in (64, 128):
        path = files["dir"] / f"sky{h}.hdr"
        shbake.write_image(path, sun_map(h))
        sh = shbake.bake(str(path))
        assert sh.source.format == "hdr"
        t = node("three_view.mjs", "equirect", path, _write(files, sh, "threejs"), files["normals"])
        b = node("babylon_view.mjs", "equirect", path, _write(files, sh, "babylon"), files["normals"], 2 * h)
        three.append(_err(t["e_probe"], t["e_view"]))
        babylon.append(_err(b["e_ours_poly"], b["e_view_poly"]))
    assert three[0] < 1e-2 and three[1] < three[0], three
    assert babylon[0] < 5e-2 and babylon[1] < babylon[0], babylon


@pytest.mark.slow
def test_babylon_clamps_bright_suns_and_bake_clamp_reproduces_it(node, files):
    """Babylon's SH tool clamps every channel at CubeMapToSphericalPolynomialTools.MAX_HDRI_VALUE
    (4096) before projecting, so for a map with a brighter sun Babylon's own diffuse lighting is
    not the file's (measured: 110% off on a real sunrise HDRI, peak 33664).  shbake's export stays
    physically right; ``bake --clamp 4096`` reproduces Babylon's view."""
    path = files["dir"] / "hot.exr"
    shbake.write_exr(path, sun_map(64, sigma=0.08, power=40000.0), compression="NO")
    errs = {}
    for clamp in (None, 4096.0):
        sh = shbake.bake(str(path), clamp=clamp)
        out = node("babylon_view.mjs", "equirect", path, _write(files, sh, "babylon"), files["normals"], 128)
        errs[clamp] = _err(out["e_ours_poly"], out["e_view_poly"])
    assert errs[None] > 0.2 and errs[4096.0] < 5e-2, errs


@pytest.mark.slow
def test_directional_lights_as_the_engines_load_them(node, tmp_path):
    """Issue 17, point 4: a map baked with two lights, exported by default (lined up with each
    engine's view of the file), and loaded by the engine's own code: three.js's ObjectLoader
    (DirectionalLight children of the LightProbe, targeting it), Babylon's DirectionalLight
    from the babylon file, and Babylon's glTF loader (KHR_lights_punctual, through its root
    node).  Each light points where the export's frame puts the baked direction (1e-6: floats
    printed in JSON; the glTF node's quaternion) and gives E⊥ as colour × intensity ×
    photometric scale (1e-9; three decodes an sRGB percentage string), and the scripts check
    in the engines' shipped shader text that a direct light meets the same Lambert 1/π as the
    SH ambient.  gltf-validator reports no error or warning for KHR_lights_punctual."""
    path = tmp_path / "room.exr"
    shbake.write_exr(path, interior(48), compression="NO")
    sh = shbake.bake(str(path), l_max=2, lights=2)
    assert len(sh.lights) == 2
    seen = {}
    for to, script, args in (("threejs", "lights_view.mjs", ["three"]),
                             ("babylon", "lights_view.mjs", ["babylon"]),
                             ("gltf", "babylon_gltf.mjs", [])):
        out = tmp_path / f"{to}{export.target(to).extension}"
        export.write(sh, to, out)
        got = node(script, *args, out)
        m, _ = export.placement(sh, to)
        assert len(got["lights"]) == 2, to
        for light, g in zip(sh.lights, got["lights"]):
            assert np.allclose(g["towards"], m @ light.direction, atol=1e-6), to
            assert np.allclose(g["irradiance"], light.irradiance, rtol=1e-9), to
        seen[to] = got
    assert all(g["target_is_probe"] and g["parent_is_probe"] for g in seen["threejs"]["lights"])
    assert seen["threejs"]["lambert"] == seen["babylon"]["lambert"] == 1 / np.pi
    assert all(g["photometric_scale"] == 1 for g in seen["babylon"]["lights"])
    assert all(g["falloff"] == g["gltf_falloff"] for g in seen["gltf"]["lights"])
    report = node("gltf_validate.mjs", tmp_path / "gltf.gltf")["issues"]
    assert report["numErrors"] == 0 and report["numWarnings"] == 0, report["messages"]
    assert not any("KHR_lights_punctual" in m["message"] for m in report["messages"])

"""The code the README and docs/engines.md show is code that runs.

A snippet is the fenced block after a ``<!-- snippet: NAME -->`` line.  The README's recipes
(the shell lines of an HDRI to a three.js probe and of a folder with ``--jobs``, and the Python
lines) run as written in a folder with small maps; the three.js and Babylon loading snippets
run verbatim in node from ``tests/engines``' packages (a ``node_modules`` link beside them),
followed by a check that reads the names they define (``THREE``, ``probe``; ``scene``,
``material``) and prints what the engine loaded.  The Babylon snippet starts from a ``scene``
whose ``environmentTexture`` is a stand-in cube (a NullEngine has no GPU to upload the
reader's own specular cube to); everything after that is the snippet's.
"""

import glob
import json
import os
import shlex
import shutil
import subprocess

import numpy as np
import pytest

import shbake
from shbake import export
from tests.helpers import PROCESS_TIMEOUT, ROOT, run_cli, snippet, sun_map

ENGINES = os.path.join(ROOT, "tests", "engines")
FRAME_MIRROR_Z = np.diag([1.0, 1.0, -1.0])  # y-up-left: Babylon's left-handed world axes


def test_every_export_target_has_a_loading_snippet():
    for name in export.TARGETS:
        assert snippet("docs/engines.md", name).strip(), name


def test_readme_loads_the_probe_as_the_engines_guide_does():
    assert snippet("README.md", "threejs") == snippet("docs/engines.md", "threejs")


def _maps(folder):
    shbake.write_exr(folder / "env.exr", sun_map(32))
    (folder / "maps").mkdir()
    for name in ("a", "b", "c"):
        shbake.write_exr(folder / "maps" / f"{name}.exr", sun_map(16 + 8 * "abc".index(name)))


def _run_shell_lines(text, cwd):
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        argv = shlex.split(line)
        assert argv[0] == "shbake", line
        args = [a for arg in argv[1:] for a in (sorted(glob.glob(str(cwd / arg))) if "*" in arg else [arg])]
        r = run_cli(*args, cwd=cwd)
        assert r.returncode == 0, (line, r.stderr)


def test_readme_recipes_run(tmp_path, monkeypatch):
    _maps(tmp_path)
    _run_shell_lines(snippet("README.md", "sh-threejs"), tmp_path)
    probe = json.loads((tmp_path / "probe.json").read_text())
    assert probe["object"]["type"] == "LightProbe" and len(probe["object"]["sh"]) == 27
    _run_shell_lines(snippet("README.md", "sh-batch"), tmp_path)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["a.json", "b.json", "c.json"]
    monkeypatch.chdir(tmp_path)
    names = {}
    exec(compile(snippet("README.md", "python"), "README.md", "exec"), names)
    assert isinstance(names["sh"], shbake.SH)


@pytest.fixture
def node_run(tmp_path):
    if shutil.which("node") is None:
        pytest.skip("node is not installed")
    if not os.path.isdir(os.path.join(ENGINES, "node_modules", "three")):
        pytest.fail("the engines' npm packages are missing: run `npm ci --prefix tests/engines`")
    os.symlink(os.path.join(ENGINES, "node_modules"), tmp_path / "node_modules")
    n = np.random.default_rng(5).normal(size=(64, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    (tmp_path / "normals.json").write_text(json.dumps(n.tolist()))

    def run(source):
        (tmp_path / "snippet.mjs").write_text(source)
        r = subprocess.run(["node", "snippet.mjs"], capture_output=True, text=True, cwd=tmp_path,
                           timeout=PROCESS_TIMEOUT)
        assert r.returncode == 0, r.stderr[-3000:]
        return json.loads(r.stdout.strip().splitlines()[-1])
    return run, n, tmp_path


@pytest.fixture(scope="module")
def sky():
    return shbake.bake(sun_map(64), lights=1)


THREE_CHECK = """
const normals = JSON.parse(readFileSync("normals.json", "utf8"));
console.log(JSON.stringify({ isLightProbe: probe.isLightProbe, intensity: probe.intensity,
  sh: probe.sh.toArray(), lights: probe.children.filter((c) => c.isDirectionalLight).length,
  e: normals.map((n) => probe.sh.getIrradianceAt(new THREE.Vector3(...n), new THREE.Vector3()).toArray()) }));
"""


@pytest.mark.slow  # node: three.js
def test_threejs_snippet_loads_the_probe_and_its_irradiance_is_shbakes(node_run, sky):
    run, n, d = node_run
    text = export.export(sky, "threejs", frame="y-up")
    (d / "probe.json").write_text(text)
    out = run(snippet("docs/engines.md", "threejs") + THREE_CHECK)
    assert out["isLightProbe"] and out["intensity"] == 1 and out["lights"] == 1
    assert out["sh"] == json.loads(text)["object"]["sh"]  # the coefficients, as exported
    want = sky.irradiance_at(n) - sum(  # the probe is the SH part; the light is its child
        np.outer(np.maximum(n @ li.direction, 0), li.irradiance) for li in sky.lights)
    assert np.abs(np.array(out["e"]) - want).max() < 1e-6 * np.abs(want).max()


BABYLON_SCENE = """import * as BABYLON from "@babylonjs/core";
const engine = new BABYLON.NullEngine();
const scene = new BABYLON.Scene(engine);
const cube = new BABYLON.InternalTexture(engine, BABYLON.InternalTextureSource.CubeRaw);
cube.isCube = true;
cube.isReady = true;
scene.environmentTexture = new BABYLON.BaseTexture(scene, cube);
"""

BABYLON_CHECK = """
const normals = JSON.parse(readFileSync("normals.json", "utf8"));
const sp = scene.environmentTexture.sphericalPolynomial, h = sp.preScaledHarmonics;
const KEYS = ["x", "y", "z", "xx", "yy", "zz", "xy", "yz", "zx"];
const SH = { l00: () => 1, l1_1: (x, y) => y, l10: (x, y, z) => z, l11: (x) => x,
  l2_2: (x, y) => x * y, l2_1: (x, y, z) => y * z, l20: (x, y, z) => 3 * z * z - 1,
  l21: (x, y, z) => z * x, l22: (x, y) => x * x - y * y };
const harmonics = ([x, y, z]) => [0, 1, 2].map((c) =>  // the SPHERICAL_HARMONICS shader path
  Object.entries(SH).reduce((s, [k, f]) => s + h[k].asArray()[c] * f(x, y, z), 0));
const poly = ([x, y, z]) => [0, 1, 2].map((c) => {  // the polynomial path: the stored numbers
  const g = (k) => sp[k].asArray()[c];
  return g("x") * x + g("y") * y + g("z") * z + g("xx") * x * x + g("yy") * y * y + g("zz") * z * z
    + g("xy") * x * y + g("yz") * y * z + g("zx") * z * x;
});
const defines = async (m) => {  // the material compiled for a mesh: its shader defines
  const mesh = BABYLON.MeshBuilder.CreateSphere(m.name, {}, scene);
  mesh.material = m;
  while (!m.isReadyForSubMesh(mesh, mesh.subMeshes[0])) await new Promise((r) => setTimeout(r, 10));
  const d = mesh.subMeshes[0].materialDefines;
  return { sh: d.SPHERICAL_HARMONICS, fromReflection: d.USESPHERICALFROMREFLECTIONMAP };
};
const byDefault = await defines(material);
const other = material.clone("polynomial");
other.brdf.useSphericalHarmonics = false;
const polynomial = await defines(other);
console.log(JSON.stringify({ stored: Object.fromEntries(KEYS.map((k) => [k, sp[k].asArray()])),
  byDefault, polynomial, f0Factor: material.metallicF0Factor, metallic: material.metallic,
  e: normals.map(harmonics), e_polynomial: normals.map(poly) }));
"""


@pytest.mark.slow  # node: Babylon
def test_babylon_snippet_sets_the_polynomial_and_renders_e_over_pi(node_run, sky):
    """Babylon 9.37.1's PBR default is the harmonics path (SPHERICAL_HARMONICS), which renders
    E/π from the stored polynomial (its FromPolynomial undoes the doubled kernel); the polynomial
    path is what ``brdf.useSphericalHarmonics = false`` selects."""
    run, n, d = node_run
    text = export.export(sky, "babylon", frame="y-up-left")
    (d / "babylon.json").write_text(text)
    out = run(BABYLON_SCENE + snippet("docs/engines.md", "babylon") + BABYLON_CHECK)
    file = json.loads(text)
    assert out["stored"] == {k: file[k] for k in out["stored"]}
    assert out["byDefault"] == {"sh": True, "fromReflection": True}
    assert out["polynomial"]["sh"] is False
    assert out["f0Factor"] == 0 and out["metallic"] == 0
    plain = shbake.SH(sky.radiance)
    want = plain.irradiance_at(n @ FRAME_MIRROR_Z) / np.pi  # Babylon's axes: z mirrored
    err = np.abs(np.array(out["e"]) - want).max() / np.abs(want).max()
    assert err < 5e-5, err  # Babylon's constants have 6 digits: measured 2e-5
    stored = np.array(out["e_polynomial"])  # the polynomial path: the doubled kernel, as stored
    lights = sum(np.outer(np.maximum(n @ np.array(li["direction"]) * -1, 0), li["diffuse"]) * li["intensity"]
                 for li in file["directionalLights"])
    assert np.abs(stored - (export.TARGETS["babylon"].evaluate(text, n) - lights) / np.pi).max() < 1e-12
    assert np.abs(stored - want).max() > 0.01 * np.abs(want).max()

"""Exports: each target's own irradiance formula, re-implemented here from its documentation
or shader source (constants as the target prints them), evaluated at random normals in the
target's frame and compared with shbake's E(n).  Tolerance 1e-5 relative: the targets' printed
6-digit constants (three.js) and the 9-digit text of sh.txt / shaders."""

import dataclasses
import json
import math
import re

import numpy as np
import pytest

import shbake
from shbake import export
from tests.helpers import interior, run_cli, sun_map


@pytest.fixture(scope="module")
def sh(tmp_path_factory):
    """Baked from a file: glTF's specular cube is made from the source map."""
    path = tmp_path_factory.mktemp("export") / "sun.exr"
    shbake.write_exr(path, sun_map(32))
    return shbake.bake(str(path), l_max=2)


@pytest.fixture(scope="module")
def normals():
    n = np.random.default_rng(11).normal(size=(200, 3))
    return n / np.linalg.norm(n, axis=1, keepdims=True)


LEFT = np.diag([1.0, 1.0, -1.0])  # Babylon and Unity are left-handed, +y up


def close(got, want, rel=1e-5):
    return np.abs(got - want).max() <= rel * np.abs(want).max()


def test_gltf(sh, normals):
    d = json.loads(export.export(sh, "gltf", frame="y-up"))  # world axes: shbake's own basis and frame
    c = np.array(d["extensions"]["EXT_lights_image_based"]["lights"][0]["irradianceCoefficients"])
    assert c.shape == (9, 3)
    x, y, z = normals.T
    p = math.pi  # the normalization the file states: real orthonormal, Condon–Shortley
    basis = np.stack([0.5 * np.sqrt(1 / p) + 0 * x, -0.5 * np.sqrt(3 / p) * y, 0.5 * np.sqrt(3 / p) * z,
                      -0.5 * np.sqrt(3 / p) * x, 0.5 * np.sqrt(15 / p) * x * y,
                      -0.5 * np.sqrt(15 / p) * y * z, 0.25 * np.sqrt(5 / p) * (3 * z * z - 1),
                      -0.5 * np.sqrt(15 / p) * x * z, 0.25 * np.sqrt(15 / p) * (x * x - y * y)], -1)
    assert close(basis @ c, sh.irradiance_at(normals))
    assert "Condon-Shortley" in d["extensions"]["EXT_lights_image_based"]["lights"][0]["extras"]["normalization"]


def test_threejs_getIrradianceAt(sh, normals):
    coeff = np.array(json.loads(export.export(sh, "threejs", frame="y-up"))["object"]["sh"]).reshape(9, 3)
    x, y, z = (normals[:, i:i + 1] for i in range(3))
    # SphericalHarmonics3.getIrradianceAt (three.js), constants as printed there
    e = (coeff[0] * 0.886227 + coeff[1] * 2.0 * 0.511664 * y + coeff[2] * 2.0 * 0.511664 * z
         + coeff[3] * 2.0 * 0.511664 * x + coeff[4] * 2.0 * 0.429043 * x * y
         + coeff[5] * 2.0 * 0.429043 * y * z + coeff[6] * (0.743125 * z * z - 0.247708)
         + coeff[7] * 2.0 * 0.429043 * x * z + coeff[8] * 0.429043 * (x * x - y * y))
    assert close(e, sh.irradiance_at(normals), rel=3e-6 * 10)


def babylon_convention(sh):
    """Babylon's value per unit albedo, times π: band l of E scaled by Â_l/π (Babylon's
    CubeMapToSphericalPolynomialTools convolves with the cosine kernel, and its
    SphericalPolynomial.FromHarmonics applies that kernel's constants a second time)."""
    f = np.repeat([shbake.a_hat(l) / math.pi for l in range(3)], [1, 3, 5])
    return shbake.SH(radiance=sh.radiance[:9] * f[:, None])


def test_babylon_computeEnvironmentIrradiance(sh, normals):
    d = json.loads(export.export(sh, "babylon", frame="y-up-left"))
    g = {k: np.array(d[k]) for k in ("x", "y", "z", "xx", "yy", "zz", "xy", "yz", "zx")}
    n = normals @ LEFT.T  # the same directions in Babylon's left-handed frame
    nx, ny, nz = (n[:, i:i + 1] for i in range(3))
    # uniforms as Babylon uploads them, then its polynomial shader path
    c1, cxx_zz, cyy_zz = g["zz"], g["xx"] - g["zz"], g["yy"] - g["zz"]
    a1 = cyy_zz * ny + g["y"]
    a2 = g["yz"] * nz + a1
    b1 = g["zx"] * nz + g["x"]
    b2 = g["xy"] * ny + b1
    b3 = cxx_zz * nx + b2
    t1 = g["z"] * nz + c1
    t2 = a2 * ny + t1
    t3 = b3 * nx + t2
    # 1e-4: shbake writes Babylon's own printed constants, and 0.886277 (Babylon) stands for
    # pi * Y_00 = 0.886227, 5.6e-5 apart
    assert close(math.pi * t3, babylon_convention(sh).irradiance_at(normals), rel=1e-4)
    assert np.allclose(np.array(d["fromArray"]), [d[k] for k in ("x", "y", "z", "xx", "yy", "zz", "yz", "zx", "xy")])


def test_filament_sh_txt(sh, normals):
    text = export.export(sh, "filament", frame="y-up")
    rows = [[float(v) for v in re.match(r"\(([^)]*)\);", ln).group(1).split(",")] for ln in text.splitlines()]
    f = np.array(rows)
    assert "// L00, irradiance, pre-scaled base" in text.splitlines()[0]
    x, y, z = (normals[:, i:i + 1] for i in range(3))
    # Filament's Irradiance_SphericalHarmonics (its shader), without the final max(..., 0)
    e = (f[0] + f[1] * y + f[2] * z + f[3] * x + f[4] * (y * x) + f[5] * (y * z)
         + f[6] * (3.0 * z * z - 1.0) + f[7] * (z * x) + f[8] * (x * x - y * y))
    assert close(math.pi * e, sh.irradiance_at(normals))


def test_unity_ShadeSH9(sh, normals):
    d = json.loads(export.export(sh, "unity", frame="y-up-left"))  # world axes, Unity's frame
    v = {k: np.array(x) for k, x in d["shaderVectors"].items()}
    shl2 = np.array(d["sh"])
    assert shl2.shape == (3, 9)
    n = normals @ LEFT.T
    n4 = np.concatenate([n, np.ones((len(n), 1))], 1)
    vb = np.stack([n[:, 0] * n[:, 1], n[:, 1] * n[:, 2], n[:, 2] * n[:, 2], n[:, 2] * n[:, 0]], -1)
    vc = n[:, 0] ** 2 - n[:, 1] ** 2
    out = np.stack([n4 @ v[f"unity_SHA{c}"] + vb @ v[f"unity_SHB{c}"] for c in "rgb"], -1)
    out += v["unity_SHC"][None, :3] * vc[:, None]
    assert close(math.pi * out, sh.irradiance_at(normals))
    # the vectors follow Unity's documented SphericalHarmonicsL2 → shader mapping
    assert np.allclose(v["unity_SHAr"], [shl2[0, 3], shl2[0, 1], shl2[0, 2], shl2[0, 0] - shl2[0, 6]])


@pytest.mark.parametrize("target", ["glsl", "hlsl"])
def test_shader_snippets(sh, normals, target):
    text = export.export(sh, target)
    assert f"{'vec3' if target == 'glsl' else 'float3'} shbake_irradiance(" in text
    expr = re.search(r"return (.*);", text, re.S).group(1)
    expr = re.sub(r"\b(?:vec3|float3)\(", "V(", expr).replace("n.x", "nx").replace("n.y", "ny").replace("n.z", "nz")
    env = {"V": lambda *a: np.array(a), "nx": normals[:, :1], "ny": normals[:, 1:2], "nz": normals[:, 2:3]}
    assert close(eval("(" + expr + ")", env), sh.irradiance_at(normals), rel=1e-7 * 20)


def test_frames_and_mirror(sh, normals):
    """In any frame M, the exported E at M·n equals shbake's E at n (checked through glTF's
    formula, which is shbake's basis)."""
    for frame, mirror in [("z-up", None), ("y-up", "x"), ("y-up-left", "y")]:
        m = export.frame_matrix(frame, mirror)
        e9 = np.array(json.loads(export.export(sh, "gltf", frame, mirror))["extensions"]
                      ["EXT_lights_image_based"]["lights"][0]["irradianceCoefficients"])
        got = shbake.SH(radiance=e9 / shbake.irradiance.a_hat_per_index(2)[:, None]).irradiance_at(normals @ m.T)
        assert close(got, sh.irradiance_at(normals)), (frame, mirror)


def test_high_order_truncates_with_warning_and_low_order_pads(normals):
    big = shbake.bake(sun_map(32), l_max=4)
    with pytest.warns(export.TruncationWarning, match="l_max 4 truncated to 2"):
        text = export.export(big, "filament")
    assert text == export.export(big.truncated(2), "filament")
    one = big.truncated(1)
    f = np.array([[float(v) for v in re.match(r"\(([^)]*)\);", ln).group(1).split(",")]
                  for ln in export.export(one, "filament").splitlines()])
    assert np.all(f[4:] == 0) and np.allclose(f[:4] * math.pi / export.A[:4, None],
                                              shbake.irradiance_coeffs(one.radiance))


def test_export_cli(tmp_path, sh):
    src = tmp_path / "e.json"
    shbake.write_json(shbake.bake(sun_map(16), l_max=3), src)
    out = tmp_path / "sh.txt"
    r = run_cli("export", src, "--to", "filament", "-o", out)
    assert r.returncode == 0 and "l_max 3 truncated to 2" in r.stderr and len(out.read_text().splitlines()) == 9
    r = run_cli("export", src, "--to", "nope", "-o", out)
    assert r.returncode == 2 and "choose from 'gltf', 'threejs', 'babylon'" in r.stderr
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "shbake.sh/1"}')
    r = run_cli("export", bad, "--to", "gltf", "-o", tmp_path / "x.gltf")
    assert r.returncode == 2 and str(bad) in r.stderr and not (tmp_path / "x.gltf").exists()
    r = run_cli("info", bad)
    assert r.returncode == 2 and str(bad) in r.stderr


def test_every_target_carries_the_lights(normals, tmp_path):
    """Issue 17, point 4: with two lights, each target's own formula (its evaluator: the engine's
    value, × π where the engine shows albedo·E/π) gives the SH part (Babylon: in its band
    convention) plus Σ E⊥ max(0, n·s) in every frame; and the units as each file states them."""
    from shbake import frames

    shbake.write_exr(tmp_path / "room.exr", interior(32))  # a file: glTF carries its specular cube
    sh = shbake.bake(str(tmp_path / "room.exr"), l_max=2, lights=2)
    assert len(sh.lights) == 2
    direct = shbake.lights.irradiance_of(sh.lights, normals)
    for name, t in export.TARGETS.items():
        for frame in frames.FRAMES:
            m = frames.frame_matrix(frame)
            text = export.export(sh, name, frame=frame)
            got = t.evaluate(text, normals @ m.T)
            want = shbake.SH(radiance=sh.radiance * t.factors(2)[:, None]).irradiance_at(normals) + direct
            # as the SH-only targets (test_house): printed digits, Babylon's 0.886277
            assert np.abs(got - want).max() < 3e-5 * np.abs(want).max(), (name, frame)
            # and the lights are really there: without them the file's value differs
            assert np.abs(got - want + direct).max() > 0.1 * np.abs(direct).max(), (name, frame)
    e = [li.irradiance for li in sh.lights]
    u = json.loads(export.export(sh, "unity"))["directionalLights"]
    assert [x["lux"] for x in u] == pytest.approx([max(v) for v in e], rel=1e-12)
    assert [x["intensity"] * math.pi for x in u] == pytest.approx([max(v) for v in e], rel=1e-12)
    g = json.loads(export.export(sh, "gltf"))
    assert "KHR_lights_punctual" in g["extensionsUsed"] and g["scenes"][0]["nodes"] == [0, 1]
    assert all(max(x["color"]) == 1.0 and x["type"] == "directional"
               for x in g["extensions"]["KHR_lights_punctual"]["lights"])
    fil = export.export(sh, "filament").splitlines()
    assert len(fil) == 11 and fil[9].startswith("// shbake light 0: LightManager::Builder(LightManager::Type::SUN)")
    # a bake without lights writes exactly what it wrote before: no light fields at all
    plain = shbake.bake(interior(32), l_max=2)
    assert "directionalLights" not in export.export(plain, "unity")
    assert "children" not in json.loads(export.export(plain, "threejs"))["object"]


def _plain_write(rad, note, ctx, lights=()):
    """A throw-away target's writer: the 9 pre-scaled F_k, then what its prepare hook gave."""
    return "".join(" ".join(repr(float(c)) for c in v) + "\n" for v in export.prescaled(rad)) + f"# {ctx}\n"


def _plain_evaluate(text, n):
    f = np.array([[float(v) for v in ln.split()] for ln in text.splitlines() if ln[0] != "#"])
    x, y, z = n.T
    return np.stack([np.ones_like(x), y, z, x, x * y, y * z, 3 * z * z - 1, x * z, x * x - y * y], -1) @ f


def test_a_new_target_is_one_registration(sh, normals, capsys):
    """A Target registered from outside the package is an ``export --to`` choice, in ``shbake
    export --help``, a row of the README table and a name export() writes (its prepare hook
    given the map and size); unregistered, it is gone from all of them."""
    import argparse

    from shbake import frames
    from shbake.cli import build_parser

    def to_choices():
        sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
        return next(a for a in sub.choices["export"]._actions if "--to" in a.option_strings).choices

    t = export.Target("throwaway", "z-up", ".txt", "a throw-away test target: the 9 F_k",
                      _plain_write, _plain_evaluate, lights="none",
                      prepare=lambda sh, m, map_path, size: {"map": map_path, "size": size})
    with export.registered(t):
        assert list(export.TARGETS)[-1] == "throwaway" and export.DEFAULT_FRAME["throwaway"] == "z-up"
        assert "throwaway" in to_choices()
        with pytest.raises(SystemExit):
            build_parser().parse_args(["export", "--help"])
        assert "throwaway" in capsys.readouterr().out
        assert "| `throwaway` | `z-up` | a throw-away test target: the 9 F_k | none |" in export.table()
        text = export.export(sh, "throwaway", map_path="m.exr", specular_size=64)
        assert text.endswith("# {'map': 'm.exr', 'size': 64}\n")
        m, what = export.placement(sh, "throwaway")  # no placements: world axes, its own frame
        assert np.array_equal(m, frames.frame_matrix("z-up")) and "frame z-up" in what
        assert close(t.evaluate(text, normals @ m.T), sh.irradiance_at(normals), rel=1e-12)
        with pytest.raises(shbake.UsageError, match="name must be a new non-empty string"):
            export.register(t)
    assert "throwaway" not in export.TARGETS and "throwaway" not in export.DEFAULT_FRAME
    assert "throwaway" not in to_choices() and "throwaway" not in export.table()
    with pytest.raises(shbake.UsageError, match="is not an export target: one of gltf, threejs"):
        export.export(sh, "throwaway")
    with pytest.raises(shbake.UsageError, match="frame must be one of"):
        export.register(dataclasses.replace(t, frame="x-up"))
    with pytest.raises(shbake.UsageError, match="writer must be callable"):
        export.register(dataclasses.replace(t, writer="text"))
    assert "throwaway" not in export.TARGETS

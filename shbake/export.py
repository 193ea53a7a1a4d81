"""Exports of 9-coefficient irradiance to engines, each in the target's own convention.

shbake's coefficients: real orthonormal SH with the Condon–Shortley phase, Mitsuba's world
(right-handed, +y up).  With the polynomials P = [1, y, z, x, xy, yz, 3z²-1, xz, x²-y²] and
Green's constants A_k (signs included), Y_k = A_k P_k, so E(n) = Σ_k (E_k A_k) P_k(n): every
target below is this "pre-scaled polynomial" F_k = E_k A_k, or its radiance form, in its frame.

=========  ========  ==========================================================================
target     frame     what is written
=========  ========  ==========================================================================
gltf       y-up      ``EXT_lights_image_based`` light with ``irradianceCoefficients`` (9×3): E_lm
                     in shbake's basis (E(n) = Σ c_k Y_k(n), Condon–Shortley; diffuse = albedo·E/π);
                     the extension leaves the normalization open, so the file says so
threejs   y-up       ``LightProbe`` JSON: ``sh`` = 27 floats of ``SphericalHarmonics3``, radiance
                     coefficients in three.js's basis (no Condon–Shortley phase: odd m negated);
                     three.js's getIrradianceAt applies Â itself, then × albedo/π
babylon   y-up-left  ``SphericalPolynomial`` (x, y, z, xx, yy, zz, xy, yz, zx): the polynomial
                     Babylon's computeEnvironmentIrradiance evaluates and its PBR multiplies by the
                     albedo, i.e. E(n)/π; left-handed (z → -z)
filament  y-up       ``sh.txt`` as ``cmgen --sh-shader`` writes it: 9 lines ``(r, g, b); // L00,
                     irradiance, pre-scaled base``, F_k / π (the shader's
                     Irradiance_SphericalHarmonics sums F_k P_k(n) and multiplies by the albedo)
unity      y-up-left ``SphericalHarmonicsL2`` sh[channel, k] = F_k / π (what ShadeSH9 sums via
                     unity_SHAr..unity_SHC, × albedo), plus those 7 shader vectors; z → -z
glsl/hlsl  y-up      ``vec3 shbake_irradiance(vec3 n)`` / ``float3 ...``: E(n) with F_k baked in
=========  ========  ==========================================================================

Directional lights (``bake --sun`` / ``--lights``, :mod:`shbake.lights`) go into each file as the
target's own directional light, in the same frame as the SH, with E⊥ (the irradiance it gives a
surface facing it) split into a colour ``E⊥ / I`` (largest channel 1) and an intensity I; each
:class:`Target` states how (``lights``, a column of :func:`table`).

Frames (``--frame``, :data:`shbake.frames.FRAMES`): ``y-up`` is shbake's own (identity);
``y-up-left`` mirrors z (left-handed, +y up: Unity, Babylon); ``z-up`` maps (x, y, z) → (x, -z, y)
(right-handed, +z up).  ``--mirror x|y|z`` mirrors one more axis.  A frame change is applied to
the coefficients exactly, per band (:func:`shbake.frames.transform`).

Every target is one :class:`Target` in :data:`TARGETS`: its name, default frame, file extension,
writer, and *reference evaluator* (``evaluate(text, normals)``: the target's own irradiance
formula, written from its source or documentation, applied to the file's text, lights
included, as E: the engine's value times π where the engine shows albedo·E/π), which the
command line, the README table and the tests iterate.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import warnings

import numpy as np

from .frames import FRAMES, frame_matrix, transform
from .irradiance import a_hat, irradiance_coeffs
from .jsonio import strict_dumps
from .result import SH

NAMES = ["L00", "L1-1", "L10", "L11", "L2-2", "L2-1", "L20", "L21", "L22"]
_S = math.sqrt
#: Y_k = A_k P_k (Green 2003, with the Condon–Shortley signs).
A = np.array([0.5 * _S(1 / math.pi), -0.5 * _S(3 / math.pi), 0.5 * _S(3 / math.pi),
              -0.5 * _S(3 / math.pi), 0.5 * _S(15 / math.pi), -0.5 * _S(15 / math.pi),
              0.25 * _S(5 / math.pi), -0.5 * _S(15 / math.pi), 0.25 * _S(15 / math.pi)])
#: three.js's basis has no Condon–Shortley phase: its coefficient k is ours times CS_SIGN[k].
CS_SIGN = np.array([1, -1, 1, -1, 1, -1, 1, -1, 1.0])


class TruncationWarning(UserWarning):
    """l_max > 2 truncated to the 9 coefficients a target holds."""


def nine(sh: SH, frame_m: np.ndarray) -> np.ndarray:
    """The 9 radiance coefficients in the target frame (l_max > 2 truncated, < 2 zero-padded)."""
    rad = np.zeros((9, 3))
    if sh.l_max > 2:
        warnings.warn(f"l_max {sh.l_max} truncated to 2 (9 coefficients)", TruncationWarning)
    n = min(9, len(sh.radiance))
    rad[:n] = sh.radiance[:n]
    return transform(rad, frame_m)  # L'(d') = L(M⁻¹ d'): c' = B(M) c


def prescaled(rad9: np.ndarray) -> np.ndarray:
    """F_k = E_k A_k: E(n) = Σ F_k P_k(n)."""
    return irradiance_coeffs(rad9) * A[:, None]


def _vec(v) -> list:
    return [float(x) for x in v]


def _polys(n: np.ndarray) -> np.ndarray:
    """P_k(n) = [1, y, z, x, xy, yz, 3z²-1, xz, x²-y²] at normals (M, 3) → (M, 9)."""
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    return np.stack([np.ones_like(x), y, z, x, x * y, y * z, 3 * z * z - 1, x * z, x * x - y * y], -1)


def _split(e) -> tuple:
    """E⊥ (3,) → (colour with its largest channel 1, intensity I): colour · I = E⊥."""
    i = float(np.max(e))
    return (np.asarray(e, np.float64) / i if i > 0 else np.zeros(3)), i


def _directional_lights(lights, row) -> dict:
    """``{"directionalLights": [row(name, -s, colour, I), ...]}`` (the direction the light
    travels, the colour and intensity of :func:`_split`), or ``{}`` without lights."""
    if not lights:
        return {}
    out = []
    for k, (s, e) in enumerate(lights):
        colour, i = _split(e)
        out.append(row(f"shbake light {k}", _vec(-np.asarray(s)), _vec(colour), i))
    return {"directionalLights": out}


def _lights_eval(rows, n) -> np.ndarray:
    """Σ (colour · I) max(0, n·s) over rows of (s towards the light, colour, I)."""
    out = np.zeros((len(n), 3))
    for s, colour, i in rows:
        out += np.maximum(n @ np.asarray(s, np.float64), 0.0)[:, None] * (np.asarray(colour) * i)
    return out


def _quat_z_to(u) -> list:
    """The unit quaternion [x, y, z, w] that turns +Z onto the unit vector ``u``."""
    z = np.array([0.0, 0.0, 1.0])
    u = np.asarray(u, np.float64)
    c = float(z @ u)
    if c < -1 + 1e-12:  # opposite: half a turn about x
        return [1.0, 0.0, 0.0, 0.0]
    axis = np.cross(z, u)
    q = np.array([*axis, 1.0 + c])
    return [float(v) for v in q / np.linalg.norm(q)]


# Babylon's glTF loader hangs the file under a root with rotation (0, 1, 0, 0) and scaling
# (1, 1, -1) (GLTFLoader._createRootNode, left-handed scenes): world = diag(-1, 1, 1) · file.  Its
# EXT_lights_image_based reads irradianceCoefficients straight into world axes, so a light
# beside them is written at diag(-1, 1, 1) · s in the file (measured in tests/test_engines.py).
_BABYLON_GLTF_ROOT = np.diag([-1.0, 1.0, 1.0])


def _srgb_percent(c: float) -> str:
    """A linear value in [0, 1] as the sRGB percentage three.js's Color.setStyle decodes."""
    c = min(max(float(c), 0.0), 1.0)
    v = 12.92 * c if c <= 0.0031308 else 1.055 * c ** (1 / 2.4) - 0.055
    return f"{100 * v:.10f}%"


def _srgb_percent_decode(text: str) -> float:
    """three.js's decoding of one percentage (SRGBToLinear of p / 100)."""
    v = float(text.rstrip("%")) / 100
    return v / 12.92 if v < 0.04045 else ((v + 0.055) / 1.055) ** 2.4


# ---------------------------------------------------------------------------------------------
# Writers: (9 radiance coefficients in the target frame, provenance note, context, lights as
# (s towards the light in the target frame, E⊥)) -> file text
# ---------------------------------------------------------------------------------------------
def _gltf(rad, note, ctx, lights=()):
    """A complete glTF 2.0 file: asset, extensionsUsed, a scene that references the light,
    and the light with irradiance and a prefiltered specular cube (images as data URIs)."""
    import base64

    from . import specular
    from ._version import __version__

    env = ctx.load_map()
    mips = specular.prefilter(env, ctx.specular_size, ctx.matrix, ctx.to_file)
    images, faces = [], []
    for mip in mips:
        faces.append([])
        for face in mip:
            data = base64.b64encode(specular.png_bytes(specular.rgbd(face))).decode("ascii")
            faces[-1].append(len(images))
            images.append({"uri": f"data:image/png;base64,{data}", "mimeType": "image/png"})
    e = irradiance_coeffs(rad)
    light = {"name": "shbake", "intensity": 1.0, "rotation": [0.0, 0.0, 0.0, 1.0],
             "irradianceCoefficients": [_vec(r) for r in e],
             "specularImageSize": int(ctx.specular_size), "specularImages": faces,
             "extras": dict(note, normalization=(
                 "irradianceCoefficients are irradiance E_lm = A_l L_lm in the real "
                 "orthonormal SH basis with the Condon-Shortley phase (Y_1,-1 = "
                 "-0.488603 y), order L00, L1-1, L10, L11, L2-2, L2-1, L20, L21, L22: "
                 "E(n) = sum c_k Y_k(n), as Babylon's loader reads them"),
                 specular=(f"{len(mips)} mips, GGX split sum (Karis 2013); mip i has alpha "
                           f"{', '.join(f'{a:.4g}' for a in specular.mip_alphas(ctx.specular_size))}"
                           f" (Babylon's lod = log2(N alpha) (mips-1)/log2 N); RGBD PNG faces "
                           f"+X -X +Y -Y +Z -Z"),
                 map=ctx.map_name)}
    doc = {"asset": {"version": "2.0", "generator": f"shbake {__version__}"},
           "extensionsUsed": ["EXT_lights_image_based"],
           "scene": 0,
           "scenes": [{"name": "shbake", "extensions": {"EXT_lights_image_based": {"light": 0}}}],
           "extensions": {"EXT_lights_image_based": {"lights": [light]}},
           "images": images}
    if lights:
        punctual = []
        for k, (s, e) in enumerate(lights):
            colour, i = _split(e)
            punctual.append({"name": f"shbake light {k}", "type": "directional",
                             "color": _vec(colour), "intensity": i,
                             "extras": {"units": "intensity in lux: color * intensity = E_perp, "
                                                 "the irradiance on a surface facing the light",
                                        "towards_light_world": _vec(s)}})
        doc["extensionsUsed"].append("KHR_lights_punctual")
        doc["extensions"]["KHR_lights_punctual"] = {"lights": punctual}
        doc["nodes"] = [{"name": f"shbake light {k}",
                         "rotation": _quat_z_to(_BABYLON_GLTF_ROOT @ s),
                         "extensions": {"KHR_lights_punctual": {"light": k}}}
                        for k, (s, _) in enumerate(lights)]
        doc["scenes"][0]["nodes"] = list(range(len(lights)))
    return strict_dumps(doc, indent=1) + "\n"


def _quat_matrix(q) -> np.ndarray:
    """The rotation matrix of a unit quaternion [x, y, z, w] (glTF's order)."""
    x, y, z, w = (float(v) for v in q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _gltf_lights(d) -> list:
    """(s, colour, I) of the file's KHR_lights_punctual nodes: +Z of the node's rotation, back
    in the SH's axes (:data:`_BABYLON_GLTF_ROOT`)."""
    lights = d.get("extensions", {}).get("KHR_lights_punctual", {}).get("lights", [])
    rows = []
    for node in d.get("nodes", []):
        k = node.get("extensions", {}).get("KHR_lights_punctual", {}).get("light")
        if k is not None:
            z = _quat_matrix(node["rotation"]) @ np.array([0.0, 0.0, 1.0])
            rows.append((_BABYLON_GLTF_ROOT @ z, lights[k]["color"], lights[k]["intensity"]))
    return rows


def _gltf_eval(text, n):
    """E(n) from irradianceCoefficients in shbake's (and Babylon's) basis."""
    d = json.loads(text)
    c = np.array(d["extensions"]["EXT_lights_image_based"]["lights"][0]["irradianceCoefficients"])
    return (_polys(n) * A) @ c + _lights_eval(_gltf_lights(d), n)


def _uuid(values) -> str:
    """A deterministic UUID for an object (three.js wants one): same coefficients, same file."""
    import hashlib
    import uuid

    return str(uuid.UUID(bytes=hashlib.sha256(np.asarray(values, np.float64).tobytes()).digest()[:16],
                         version=5))


def _threejs(rad, note, ctx=None, lights=()):
    t = rad * CS_SIGN[:, None]
    sh = [float(v) for v in t.ravel()]
    probe = _uuid(sh)
    obj = {"uuid": probe, "type": "LightProbe", "name": "shbake", "layers": 1,
           "matrix": [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
           "up": [0.0, 1.0, 0.0], "color": 16777215, "intensity": 1.0, "sh": sh,
           "userData": {"shbake": dict(note, normalization=(
               "sh: SphericalHarmonics3 radiance coefficients (three.js basis, without the "
               "Condon-Shortley phase); three.js applies the cosine kernel in getIrradianceAt"))}}
    if lights:
        obj["children"] = []
        for k, (s, e) in enumerate(lights):
            colour, i = _split(e)
            obj["children"].append({
                "uuid": _uuid([k, *s, *e]), "type": "DirectionalLight", "name": f"shbake light {k}",
                "layers": 1, "matrix": [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0,
                                        *_vec(s), 1.0],
                "up": [0.0, 1.0, 0.0], "color": f"rgb({', '.join(_srgb_percent(c) for c in colour)})",
                "intensity": i, "target": probe,
                "userData": {"shbake": {"units": "color * intensity = E_perp (linear; the colour "
                                                 "string is sRGB, decoded by ColorManagement)",
                                        "irradiance": _vec(e)}}})
    return strict_dumps({"metadata": {"version": 4.7, "type": "Object", "generator": "shbake"},
                       "object": obj}, indent=1) + "\n"


def _threejs_eval(text, n):
    """SphericalHarmonics3.getIrradianceAt, with the constants three.js prints."""
    obj = json.loads(text)["object"]
    c = np.array(obj["sh"]).reshape(9, 3)
    rows = [(child["matrix"][12:15],
             [_srgb_percent_decode(v) for v in re.match(r"rgb\((.*)\)", child["color"]).group(1).split(",")],
             child["intensity"]) for child in obj.get("children", [])]
    x, y, z = (n[:, i:i + 1] for i in range(3))
    return _lights_eval(rows, n) + (c[0] * 0.886227 + c[1] * 2.0 * 0.511664 * y + c[2] * 2.0 * 0.511664 * z
            + c[3] * 2.0 * 0.511664 * x + c[4] * 2.0 * 0.429043 * x * y
            + c[5] * 2.0 * 0.429043 * y * z + c[6] * (0.743125 * z * z - 0.247708)
            + c[7] * 2.0 * 0.429043 * x * z + c[8] * 0.429043 * (x * x - y * y))


_BABYLON_ORDER = ("x", "y", "z", "xx", "yy", "zz", "yz", "zx", "xy")  # SphericalPolynomial.FromArray


#: Babylon's SphericalPolynomial.updateFromHarmonics constants, as Babylon prints them
#: (Maths/sphericalPolynomial.pure.js; 0.886277 is Babylon's value of π·Y_00 = 0.886227).
_BAB_C = {"lin": 1.02333, "c00": 0.886277, "c20": 0.247708, "c22": 0.429043, "zz20": 0.495417,
          "cross": 0.858086}


def babylon_polynomial(rad) -> dict:
    """The SphericalPolynomial Babylon itself computes for radiance coefficients ``rad`` (9, 3)
    in its frame.

    Babylon's chain (CubeMapToSphericalPolynomialTools, and its glTF loader likewise): the
    radiance SH are convolved with the cosine kernel (``convertIncidentRadianceToIrradiance``,
    Â_l), divided by π (``convertIrradianceToLambertianRadiance``), and then turned into a
    polynomial by ``SphericalPolynomial.FromHarmonics``, whose constants apply the kernel a
    second time (and divide by π).  So band 1 holds 2/3 and band 2 1/4 of the physical E/π:
    Babylon's convention,
    which its default PBR path renders; shbake writes the same numbers Babylon computes.
    """
    h = irradiance_coeffs(rad) / math.pi  # what Babylon's SphericalHarmonics hold
    c = {k: v / math.pi for k, v in _BAB_C.items()}  # updateFromHarmonics ends with 1/π
    return {"x": -c["lin"] * h[3], "y": -c["lin"] * h[1], "z": c["lin"] * h[2],
            "xx": c["c00"] * h[0] - c["c20"] * h[6] + c["c22"] * h[8],
            "yy": c["c00"] * h[0] - c["c20"] * h[6] - c["c22"] * h[8],
            "zz": c["c00"] * h[0] + c["zz20"] * h[6],
            "yz": -c["cross"] * h[5], "zx": -c["cross"] * h[7], "xy": c["cross"] * h[4]}


def _babylon(rad, note, ctx=None, lights=()):
    poly = babylon_polynomial(rad)
    extra = _directional_lights(lights, lambda name, away, colour, i: {
        "name": name, "direction": away, "diffuse": colour, "intensity": i,
        "units": "new DirectionalLight(name, Vector3.FromArray(direction)); diffuse * "
                 "intensity = E_perp in lux (photometric scale 1; PBR Lambert 1/pi)"})
    return strict_dumps({**{k: _vec(v) for k, v in poly.items()}, **extra,
                       "fromArray": [_vec(poly[k]) for k in _BABYLON_ORDER],
                       "shbake": dict(note, normalization=(
                           "SphericalPolynomial in Babylon's own convention, the numbers Babylon "
                           "computes for an environment texture (SphericalPolynomial.FromArray("
                           "fromArray)): band 0 is E/pi, band 1 2/3 and band 2 1/4 of E/pi "
                           "(Babylon applies the cosine kernel twice)"))},
                      indent=1) + "\n"


def _babylon_eval(text, n):
    """Babylon's polynomial shader path (computeEnvironmentIrradiance) × π: Babylon's value, in
    its convention (band factors Â_l/π, see :func:`babylon_polynomial`)."""
    d = json.loads(text)
    g = {k: np.array(d[k]) for k in _BABYLON_ORDER}
    rows = [(-np.asarray(li["direction"]), li["diffuse"], li["intensity"])
            for li in d.get("directionalLights", [])]
    nx, ny, nz = (n[:, i:i + 1] for i in range(3))
    return _lights_eval(rows, n) + math.pi * (g["x"] * nx + g["y"] * ny + g["z"] * nz + g["xx"] * nx * nx
                      + g["yy"] * ny * ny + g["zz"] * nz * nz + g["xy"] * nx * ny
                      + g["yz"] * ny * nz + g["zx"] * nz * nx)


def _filament(rad, note, ctx=None, lights=()):
    f = prescaled(rad) / math.pi
    text = "".join(f"({v[0]:.9f}, {v[1]:.9f}, {v[2]:.9f}); // {NAMES[k]}, irradiance, pre-scaled base\n"
                   for k, v in enumerate(f))
    for k, (s, e) in enumerate(lights):
        c, i = _split(e)
        d = -np.asarray(s)
        text += (f"// shbake light {k}: LightManager::Builder(LightManager::Type::SUN)"
                 f".direction({{{d[0]:.9g}, {d[1]:.9g}, {d[2]:.9g}}})"
                 f".color({{{c[0]:.9g}, {c[1]:.9g}, {c[2]:.9g}}}).intensity({i:.9g})"
                 f"  // lux; color * intensity = E_perp\n")
    return text


_FILAMENT_LIGHT = re.compile(r"^// shbake light \d+: .*\.direction\(\{([^}]*)\}\)\.color\(\{([^}]*)\}\)"
                             r"\.intensity\(([^)]*)\)", re.M)


def _filament_eval(text, n):
    """Filament's Irradiance_SphericalHarmonics (without its final max(..., 0)) × π."""
    f = np.array([[float(v) for v in re.match(r"\(([^)]*)\);", ln).group(1).split(",")]
                  for ln in text.splitlines() if ln.startswith("(")])
    rows = [(-np.array([float(v) for v in d.split(",")]), [float(v) for v in c.split(",")], float(i))
            for d, c, i in _FILAMENT_LIGHT.findall(text)]
    return _lights_eval(rows, n) + math.pi * (_polys(n) @ f)


def _unity(rad, note, ctx=None, lights=()):
    u = (prescaled(rad) / math.pi).T  # sh[channel, k]
    vectors = {}
    for c, ch in enumerate("rgb"):
        vectors[f"unity_SHA{ch}"] = [u[c, 3], u[c, 1], u[c, 2], u[c, 0] - u[c, 6]]
        vectors[f"unity_SHB{ch}"] = [u[c, 4], u[c, 5], 3 * u[c, 6], u[c, 7]]
    vectors["unity_SHC"] = [u[0, 8], u[1, 8], u[2, 8], 1.0]
    extra = _directional_lights(lights, lambda name, away, colour, i: {
        "name": name, "forward": away, "color": colour, "intensity": i / math.pi, "lux": i,
        "units": "transform.rotation = Quaternion.LookRotation(forward); color linear "
                 "(a Linear-colour-space project, lightsUseLinearIntensity); built-in and "
                 "URP: color * intensity = E_perp / pi (Unity's Lambert has no 1/pi, as "
                 "ShadeSH9 holds E/pi); HDRP: intensity in lux = lux"})
    return strict_dumps({"sh": [_vec(r) for r in u], **extra,
                       "shaderVectors": {k: _vec(v) for k, v in vectors.items()},
                       "shbake": dict(note, normalization=(
                           "SphericalHarmonicsL2 sh[channel, k] as ShadeSH9 sums them: "
                           "E(n)/pi, Unity's left-handed frame"))}, indent=1) + "\n"


def _unity_eval(text, n):
    """ShadeSH9 from the unity_SH* vectors × π."""
    d = json.loads(text)
    v = {k: np.array(x) for k, x in d["shaderVectors"].items()}
    rows = [(-np.asarray(li["forward"]), li["color"], li["intensity"])
            for li in d.get("directionalLights", [])]
    n4 = np.concatenate([n, np.ones((len(n), 1))], 1)
    vb = np.stack([n[:, 0] * n[:, 1], n[:, 1] * n[:, 2], n[:, 2] * n[:, 2], n[:, 2] * n[:, 0]], -1)
    out = np.stack([n4 @ v[f"unity_SHA{c}"] + vb @ v[f"unity_SHB{c}"] for c in "rgb"], -1)
    return math.pi * (out + v["unity_SHC"][None, :3] * (n[:, 0] ** 2 - n[:, 1] ** 2)[:, None]
                      + _lights_eval(rows, n))


_TERMS = ["", " * n.y", " * n.z", " * n.x", " * (n.x * n.y)", " * (n.y * n.z)",
          " * (3.0 * n.z * n.z - 1.0)", " * (n.x * n.z)", " * (n.x * n.x - n.y * n.y)"]


def _shader(vec):
    def write(rad, note, ctx=None, lights=()):
        body = "\n         + ".join(f"{vec}({v[0]:.9g}, {v[1]:.9g}, {v[2]:.9g}){_TERMS[k]}"
                                     for k, v in enumerate(prescaled(rad)))
        for k, (s, e) in enumerate(lights):
            body += (f"\n         + {vec}({e[0]:.9g}, {e[1]:.9g}, {e[2]:.9g}) * max(dot(n, "
                     f"{vec}({s[0]:.9g}, {s[1]:.9g}, {s[2]:.9g})), 0.0)  /* shbake light {k}: "
                     f"E_perp max(0, n.s) */")
        return (f"// shbake: irradiance E(n) = integral of L max(0, n.w) dw (frame {note['frame']});\n"
                f"// n must be unit length; a Lambertian surface shows albedo * E / pi.\n"
                f"{vec} shbake_irradiance({vec} n) {{\n    return {body};\n}}\n")
    return write


def _shader_eval(text, n):
    """The snippet's expression: the 9 vectors it bakes in, times its polynomial terms."""
    expr = re.search(r"return (.*);", text, re.S).group(1)
    terms = expr.split("\n")
    vec = r"(?:vec3|float3)\(([^)]*)\)"
    f = np.array([[float(x) for x in re.search(vec, t).group(1).split(",")] for t in terms
                  if "max(dot" not in t])
    rows = []
    for t in terms:
        if "max(dot" in t:
            e, s = (np.array([float(x) for x in v.split(",")]) for v in re.findall(vec, t))
            rows.append((s, e, 1.0))
    return _polys(n) @ f + _lights_eval(rows, n)


@dataclasses.dataclass(frozen=True)
class Placement:
    """How an engine shows a source file of one model: ``matrix`` takes shbake's world
    directions to the engine's coordinates of the same texel; ``loader`` names the engine's
    standard loader that shows it so; ``measured`` says where that was measured (the tests)."""

    matrix: np.ndarray
    loader: str
    measured: str


_RY90 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # (x, y, z) -> (z, y, -x)
_MX = np.diag([-1.0, 1.0, 1.0])


@dataclasses.dataclass(frozen=True)
class Target:
    """An export target: ``name``, ``frame`` (its world axes, in :data:`shbake.frames.FRAMES`),
    file ``extension``, ``holds`` (what the file holds, for the README table), ``writer``
    (9 radiance coefficients in the target frame, provenance note → text), ``evaluate``
    (text, unit normals (M, 3) in the target frame → the engine's irradiance value (M, 3), by
    the target's own formula), ``placements`` (source model → :class:`Placement`: how the
    engine shows a file of that model, used by default) and ``band_factors`` (per band l, the
    engine's value relative to the physical E: 1, except Babylon's doubled kernel), ``lights``
    (how a directional light is written, with its units, for the README table)."""

    name: str
    frame: str
    extension: str
    holds: str
    writer: object
    evaluate: object
    placements: dict = dataclasses.field(default_factory=dict)
    band_factors: object = None
    needs_map: bool = False
    lights: str = ""

    def factors(self, l_max: int = 2) -> np.ndarray:
        """Per-index factors of the engine's value relative to E (ones by default)."""
        from .conventions import band_of_index

        f = self.band_factors or (lambda l: 1.0)
        return np.array([f(int(l)) for l in band_of_index(l_max)])


#: The export targets, in the order the command line and the README list them.
TARGETS = {t.name: t for t in (
    Target("gltf", "y-up", ".gltf", "a complete glTF 2.0 file: `asset`, `extensionsUsed`, a "
           "scene that references an `EXT_lights_image_based` light: `irradianceCoefficients` "
           "9×3 = E_lm in shbake's (and Babylon's) basis, and `specularImages`: a GGX-prefiltered "
           "cube mip chain (RGBD PNGs, `--specular-size`, mips down to 16²) from the same map",
           _gltf, _gltf_eval,
           placements={"latlong": Placement(_MX, "Babylon.js's glTF loader (the extension's "
                                            "reference implementation) as EXRCubeTexture",
                                            "tests/test_gltf.py"),
                       "cube": Placement(np.eye(3), "Babylon.js's glTF loader as CubeTexture",
                                         "tests/test_gltf.py")},
           needs_map=True,
           lights="`KHR_lights_punctual` `directional` light on a node whose −Z points away from the light (placed as Babylon's loader, the reference, puts it beside the SH); `color` · `intensity` (lux) = E⊥"),
    Target("threejs", "y-up", ".json", "`LightProbe` as `Object3D.toJSON` writes it, for "
           "`ObjectLoader`: `object.sh` = 27 radiance coefficients in three.js's basis (no "
           "Condon–Shortley phase, so odd m are negated); three.js applies Â itself",
           _threejs, _threejs_eval,
           placements={
               "latlong": Placement(_RY90, "three.js (EXRLoader / RGBELoader, "
                                    "EquirectangularReflectionMapping)",
                                    "tests/engines/three_view.mjs: EXRLoader's pixels at the "
                                    "shader's equirectUv"),
               "cube": Placement(_MX, "three.js (CubeTextureLoader: px nx py ny pz nz)",
                                 "tests/engines/three_view.mjs: LightProbeGenerator."
                                 "fromCubeTexture")},
           lights="`DirectionalLight` children of the `LightProbe`: position s, target the probe; `color` · `intensity` = E⊥, the colour written as an sRGB percentage string that ColorManagement decodes exactly; three's direct light and probe both meet Lambert 1/π"),
    Target("babylon", "y-up-left", ".json", "`SphericalPolynomial` x, y, z, xx, yy, zz, xy, yz, "
           "zx (and `fromArray` order) in Babylon's own convention: the numbers Babylon "
           "computes for the same file (band 1 is 2/3 and band 2 1/4 of E/π: Babylon applies "
           "the cosine kernel twice)", _babylon, _babylon_eval,
           placements={
               "latlong": Placement(_MX, "Babylon.js (EXRCubeTexture / HDRCubeTexture)",
                                    "tests/engines/babylon_view.mjs: EXRCubeTexture's data path"),
               "cube": Placement(np.eye(3), "Babylon.js (CubeTexture)",
                                 "tests/engines/babylon_view.mjs: its cube-map SH tool")},
           band_factors=lambda l: a_hat(l) / math.pi,
           lights="`directionalLights`: `direction` = −s, `diffuse` · `intensity` = E⊥ in lux (a DirectionalLight's photometric scale is 1; PBR Lambert 1/π)"),
    Target("filament", "y-up", ".txt", "`sh.txt` as `cmgen --sh-shader` writes it: 9 lines "
           "`(r, g, b); // L00, irradiance, pre-scaled base`, E_k·A_k/π", _filament, _filament_eval,
           placements={  # read, not run: cmgen is a native tool
               "latlong": Placement(np.eye(3), "Filament (cmgen's cubemap, mirrored by cmgen's "
                                    "default)", "read: cmgen.cpp and ibl/CubemapUtils.cpp "
                                    "(equirectangularToCubemap, then mirrorCubemap)"),
               "cube": Placement(_MX, "Filament (cmgen's cubemap, mirrored by cmgen's default)",
                                 "read: cmgen.cpp (mirrorCubemap: N -> (-N.x, N.y, N.z))")},
           lights="a `// shbake light k:` line per light after the 9: the `LightManager::Type::SUN` builder call, `direction` −s, linear `color`, `intensity` in lux (Fd_Lambert is 1/π)"),
    Target("unity", "y-up-left", ".json", "`SphericalHarmonicsL2` `sh[channel, k]` as `ShadeSH9` "
           "sums them (E/π), plus `unity_SHAr…unity_SHC`", _unity, _unity_eval,
           placements={  # read, not run: Unity's built-in shaders (MIT) and its cube faces
               "latlong": Placement(np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
                                    "Unity (Skybox/Panoramic)", "read: Skybox-Panoramic.shader "
                                    "(ToRadialCoords: u = 0.5 - atan2(z, x)/2pi, v = 1 - acos(y)/pi)"),
               "cube": Placement(np.eye(3), "Unity (cubemap import)",
                                 "read: the D3D/OpenGL face table, numerically in Unity's "
                                 "left-handed axes, as Babylon (measured)")},
           lights="`directionalLights`: `forward` = −s (`Quaternion.LookRotation`), linear `color`; `intensity` = E⊥/π for built-in and URP (Unity's Lambert has no 1/π, as ShadeSH9 holds E/π), `lux` = E⊥ for HDRP"),
    Target("glsl", "y-up", ".glsl", "`vec3 shbake_irradiance(vec3 n)` returning E(n) with the "
           "coefficients baked in", _shader("vec3"), _shader_eval,
           lights="one added term per light, `E⊥ * max(dot(n, s), 0.0)`"),
    Target("hlsl", "y-up", ".hlsl", "`float3 shbake_irradiance(float3 n)` returning E(n)",
           _shader("float3"), _shader_eval,
           lights="one added term per light, `E⊥ * max(dot(n, s), 0.0)`"),
)}
#: Kept for callers: each target's default frame.
DEFAULT_FRAME = {name: t.frame for name, t in TARGETS.items()}


def target(name: str) -> Target:
    """The registered :class:`Target` ``name`` (UsageError lists the targets)."""
    from .errors import UsageError

    if name not in TARGETS:
        raise UsageError(f"export target must be one of {', '.join(TARGETS)}, got {name!r}")
    return TARGETS[name]


def table() -> str:
    """The README's export table (Markdown), from the registry."""
    rows = ["| `--to` | default `--frame` | what the file holds (the target's own convention) | "
            "directional lights (`--sun`, `--lights`; s towards the light) |",
            "| --- | --- | --- | --- |"]
    rows += [f"| `{t.name}` | `{t.frame}` | {t.holds} | {t.lights} |" for t in TARGETS.values()]
    return "\n".join(rows) + "\n"


def source_model(sh: SH) -> str | None:
    """The model (latlong, cube, angular) of the file the coefficients were baked from, from
    ``source.layout``; None for probes, grids and arrays without a layout."""
    layout = dict(sh.source).get("layout")
    if not layout:
        return None
    from . import layouts

    return getattr(layouts.get(layout), "model", None) if layout in layouts.names() else None


def placement(sh: SH, to: str, frame: str | None = None, mirror: str | None = None) -> tuple:
    """(matrix, description) of the frame an export writes in.

    By default the engine's view of the source file (:class:`Placement` of the source's
    model), so that the exported lighting lines up with the engine showing that same file
    through its standard loader; coefficients with no source file (probes, grids, arrays) use
    the target's world axes.  An explicit ``frame`` selects world axes in that named frame.

    Parameters
    ----------
    sh : SH
        The coefficients (``source.layout`` says the source's model).
    to : str
        A name in :data:`TARGETS`.
    frame : str, optional
        A name in :data:`shbake.frames.FRAMES`: world axes in that frame.
    mirror : {"x", "y", "z"}, optional
        Mirror one more axis.

    Returns
    -------
    tuple
        (3×3 matrix from shbake's world to the written frame, one-line description).

    Raises
    ------
    UsageError
        An unknown target, frame or mirror axis.
    """
    t = target(to)
    model = source_model(sh)
    shown = {"latlong": "lat-long", "cube": "cube-map", "angular": "angular"}.get(model, model)
    if frame is None and model in t.placements:
        p = t.placements[model]
        m, what = p.matrix, f"lined up with {p.loader} showing the {shown} source file"
    else:
        why = "" if frame is not None else (
            " (no source file)" if model is None else f" (no {to} loader shows a {shown} file)")
        frame = frame or t.frame
        m = frame_matrix(frame)
        what = f"world axes, frame {frame}{why}"
    if mirror:
        from .frames import mirror_matrix

        m, what = mirror_matrix(mirror) @ m, f"{what}, mirrored in {mirror}"
    return m, what


def _context(sh: SH, matrix, map_path=None, specular_size=None, layout="auto"):
    """What a writer may need beyond the 9 coefficients: the placement, and the source map
    (loaded on demand: ``map_path``, else the file the coefficients were baked from), read as
    the bake read it (layout, flip), with the bake's mirror and rotation composed in."""
    import types

    from . import specular
    from .errors import UsageError
    from .frames import mirror_matrix

    src = dict(sh.source)
    path = map_path or src.get("faces") or src.get("path")
    to_file = np.eye(3)
    if map_path is None:
        if src.get("rotation") is not None:
            to_file = np.asarray(src["rotation"], np.float64).T @ to_file  # L(R⁻¹ω)
        if src.get("mirror"):
            to_file = mirror_matrix(src["mirror"]) @ to_file

    def load_map():
        from .baking import load

        if not path:
            raise UsageError("export --to gltf needs the map for its specular images: these "
                             "coefficients name no source file; give --map ENV.exr")
        if map_path is not None:
            return load(map_path, layout=layout)
        if isinstance(path, str) and not os.path.exists(path):
            raise UsageError(f"export --to gltf needs the map for its specular images: the "
                             f"source {path} is not there; give --map ENV.exr")
        return load(path, layout=src.get("layout", "auto"), flip=bool(src.get("flip")))

    size = specular.check_size(specular_size) if specular_size is not None else None
    ctx = types.SimpleNamespace(sh=sh, matrix=matrix, to_file=to_file, load_map=load_map,
                                map_name=str(path) if path else None)
    if size is None:
        px = src.get("width", 0) * src.get("height", 0)
        natural = int(math.sqrt(px / 6)) if px else 128
        size = max(2 * specular.LOWEST_MIP, min(256, 1 << max(0, natural.bit_length() - 1)))
    ctx.specular_size = size
    return ctx


def export(sh: SH, to: str, frame: str | None = None, mirror: str | None = None,
           map_path=None, specular_size: int | None = None) -> str:
    """The text of target ``to``'s file for these coefficients.

    Parameters
    ----------
    sh : SH
        The coefficients (l_max > 2 is truncated with a :class:`TruncationWarning`).
    to : str
        A name in :data:`TARGETS`.
    frame : str, optional
        World axes in this named frame (:data:`shbake.frames.FRAMES`) instead of the engine's
        view of the source file (:func:`placement`).
    mirror : {"x", "y", "z"}, optional
        Mirror one more axis.
    map_path : str or os.PathLike, optional
        The map for targets that carry images (glTF's specular cube); default: the file the
        coefficients were baked from (``source.path``).
    specular_size : int, optional
        glTF: face size of the specular cube's mip 0, a power of two >= 32 (default: about the
        map's own face size, at most 256).

    Returns
    -------
    str
        The file's text.

    Raises
    ------
    UsageError
        An unknown target, frame or mirror axis, a bad specular size, or a glTF export whose
        map cannot be found.
    InputError
        The map cannot be read.
    """
    t = target(to)
    m, what = placement(sh, to, frame, mirror)
    ctx = _context(sh, m, map_path, specular_size) if t.needs_map else None
    note = {"generator": "shbake", "frame": what, "matrix": [[float(v) for v in r] for r in m],
            "source_frame": sh.frame}
    lights = [(m @ light.direction, light.irradiance) for light in sh.lights]
    return t.writer(nine(sh, m), note, ctx, lights)


def write(sh: SH, to: str, path, frame: str | None = None, mirror: str | None = None,
          map_path=None, specular_size: int | None = None) -> None:
    """Write :func:`export`'s text to ``path`` atomically (same parameters, plus the path).

    Raises
    ------
    UsageError
        An unknown target, frame or mirror axis.
    OutputError
        The file cannot be written.
    """
    from .atomic import write_text

    write_text(path, export(sh, to, frame, mirror, map_path, specular_size))


assert set(DEFAULT_FRAME.values()) <= set(FRAMES), "every target's frame is a named frame"

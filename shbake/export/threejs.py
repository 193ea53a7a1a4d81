"""three.js: a ``LightProbe`` as ``Object3D.toJSON`` writes it, for ``ObjectLoader``.

=========  ========  ==========================================================================
target     frame     what is written
=========  ========  ==========================================================================
threejs    y-up      ``LightProbe`` JSON: ``sh`` = 27 floats of ``SphericalHarmonics3``, radiance
                     coefficients in three.js's basis (no Condon–Shortley phase: odd m negated);
                     three.js's getIrradianceAt applies Â itself, then × albedo/π
=========  ========  ==========================================================================

The reference evaluator is ``SphericalHarmonics3.getIrradianceAt`` (src/math/
SphericalHarmonics3.js) with the constants three.js prints (0.886227 = π·Y_00, 1.023328 =
2π/3·Y_1m, ...: Ramamoorthi and Hanrahan's Â_l Y_lm).  Directional lights are
``DirectionalLight`` children of the probe; their colour is an sRGB percentage string, which
``Color.setStyle`` decodes exactly back to the linear value (three.js's ColorManagement).
"""

from __future__ import annotations

import hashlib
import json
import re
import uuid

import numpy as np

from ..jsonio import strict_dumps
from .core import MIRROR_X, Placement, Target, _lights_eval, _split, _vec, register

#: three.js's basis has no Condon–Shortley phase: its coefficient k is ours times CS_SIGN[k].
CS_SIGN = np.array([1, -1, 1, -1, 1, -1, 1, -1, 1.0])
_RY90 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # (x, y, z) -> (z, y, -x)


def _srgb_percent(c: float) -> str:
    """A linear value in [0, 1] as the sRGB percentage three.js's Color.setStyle decodes."""
    c = min(max(float(c), 0.0), 1.0)
    v = 12.92 * c if c <= 0.0031308 else 1.055 * c ** (1 / 2.4) - 0.055
    return f"{100 * v:.10f}%"


def _srgb_percent_decode(text: str) -> float:
    """three.js's decoding of one percentage (SRGBToLinear of p / 100)."""
    v = float(text.rstrip("%")) / 100
    return v / 12.92 if v < 0.04045 else ((v + 0.055) / 1.055) ** 2.4


def _uuid(values) -> str:
    """A deterministic UUID for an object (three.js wants one): same coefficients, same file."""
    return str(uuid.UUID(bytes=hashlib.sha256(np.asarray(values, np.float64).tobytes()).digest()[:16],
                         version=5))


def write(rad, note, ctx=None, lights=()):
    """The ``LightProbe`` JSON, lights as its ``DirectionalLight`` children."""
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


def evaluate(text, n):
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


TARGET = register(Target(
    "threejs", "y-up", ".json", "`LightProbe` as `Object3D.toJSON` writes it, for "
    "`ObjectLoader`: `object.sh` = 27 radiance coefficients in three.js's basis (no "
    "Condon–Shortley phase, so odd m are negated); three.js applies Â itself",
    write, evaluate,
    placements={
        "latlong": Placement(_RY90, "three.js (EXRLoader / RGBELoader, "
                             "EquirectangularReflectionMapping)",
                             "tests/engines/three_view.mjs: EXRLoader's pixels at the "
                             "shader's equirectUv"),
        "cube": Placement(MIRROR_X, "three.js (CubeTextureLoader: px nx py ny pz nz)",
                          "tests/engines/three_view.mjs: LightProbeGenerator."
                          "fromCubeTexture")},
    lights="`DirectionalLight` children of the `LightProbe`: position s, target the probe; `color` · `intensity` = E⊥, the colour written as an sRGB percentage string that ColorManagement decodes exactly; three's direct light and probe both meet Lambert 1/π"))

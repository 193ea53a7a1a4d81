"""Babylon.js: the ``SphericalPolynomial`` Babylon itself computes for the same lighting.

=========  =========  =========================================================================
target     frame      what is written
=========  =========  =========================================================================
babylon    y-up-left  ``SphericalPolynomial`` (x, y, z, xx, yy, zz, xy, yz, zx): the polynomial
                      Babylon's computeEnvironmentIrradiance evaluates and its PBR multiplies by
                      the albedo, i.e. E(n)/π in bands 0, and 2/3, 1/4 of it in bands 1, 2 (the
                      kernel applied twice, :func:`babylon_polynomial`); left-handed (z → -z)
=========  =========  =========================================================================

Babylon's chain and constants are its own (CubeMapToSphericalPolynomialTools,
Maths/sphericalPolynomial.pure.js, and its glTF loader likewise); the reference evaluator is its
shader's ``computeEnvironmentIrradiance`` (the polynomial path) × π.
"""

from __future__ import annotations

import json
import math

import numpy as np

from ..jsonio import strict_dumps
from ..irradiance import a_hat, irradiance_coeffs
from .core import MIRROR_X, Placement, Target, _directional_lights, _lights_eval, _vec, register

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
    Babylon's convention, which its polynomial shader path renders as stored
    (``brdf.useSphericalHarmonics = false``); its default harmonics path recovers E/π from it
    (``SphericalHarmonics.FromPolynomial``).  shbake writes the same numbers Babylon computes.
    """
    h = irradiance_coeffs(rad) / math.pi  # what Babylon's SphericalHarmonics hold
    c = {k: v / math.pi for k, v in _BAB_C.items()}  # updateFromHarmonics ends with 1/π
    return {"x": -c["lin"] * h[3], "y": -c["lin"] * h[1], "z": c["lin"] * h[2],
            "xx": c["c00"] * h[0] - c["c20"] * h[6] + c["c22"] * h[8],
            "yy": c["c00"] * h[0] - c["c20"] * h[6] - c["c22"] * h[8],
            "zz": c["c00"] * h[0] + c["zz20"] * h[6],
            "yz": -c["cross"] * h[5], "zx": -c["cross"] * h[7], "xy": c["cross"] * h[4]}


def write(rad, note, ctx=None, lights=()):
    """The polynomial as named fields and as ``fromArray``, lights as ``directionalLights``."""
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


def evaluate(text, n):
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


TARGET = register(Target(
    "babylon", "y-up-left", ".json", "`SphericalPolynomial` x, y, z, xx, yy, zz, xy, yz, "
    "zx (and `fromArray` order) in Babylon's own convention: the numbers Babylon "
    "computes for the same file (band 1 is 2/3 and band 2 1/4 of E/π: Babylon applies "
    "the cosine kernel twice)", write, evaluate,
    placements={
        "latlong": Placement(MIRROR_X, "Babylon.js (EXRCubeTexture / HDRCubeTexture)",
                             "tests/engines/babylon_view.mjs: EXRCubeTexture's data path"),
        "cube": Placement(np.eye(3), "Babylon.js (CubeTexture)",
                          "tests/engines/babylon_view.mjs: its cube-map SH tool")},
    band_factors=lambda l: a_hat(l) / math.pi,
    lights="`directionalLights`: `direction` = −s, `diffuse` · `intensity` = E⊥ in lux (a DirectionalLight's photometric scale is 1; PBR Lambert 1/π)"))

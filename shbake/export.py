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

Frames (``--frame``): ``y-up`` is shbake's own (identity); ``y-up-left`` mirrors z (left-handed,
+y up: Unity, Babylon); ``z-up`` maps (x, y, z) → (x, -z, y) (right-handed, +z up: Blender,
Unreal's axes before its handedness).  ``--mirror x|y|z`` mirrors one more axis.  A frame change is
applied to the coefficients exactly (per band, :func:`shbake.project.band_matrices`).
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np

from .irradiance import irradiance_coeffs
from .project import band_matrices
from .result import SH

TARGETS = ("gltf", "threejs", "babylon", "filament", "unity", "glsl", "hlsl")
DEFAULT_FRAME = {"gltf": "y-up", "threejs": "y-up", "babylon": "y-up-left", "filament": "y-up",
                 "unity": "y-up-left", "glsl": "y-up", "hlsl": "y-up"}
FRAMES = {"y-up": np.eye(3), "y-up-left": np.diag([1.0, 1.0, -1.0]),
          "z-up": np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])}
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


def frame_matrix(frame: str, mirror: str | None = None) -> np.ndarray:
    if frame not in FRAMES:
        raise ValueError(f"export: frame must be one of {', '.join(FRAMES)}, got {frame!r}")
    m = FRAMES[frame].copy()
    if mirror:
        if mirror not in ("x", "y", "z"):
            raise ValueError(f"export: mirror must be x, y or z, got {mirror!r}")
        m = np.diag([-1.0 if a == mirror else 1.0 for a in "xyz"]) @ m
    return m


def nine(sh: SH, frame_m: np.ndarray) -> np.ndarray:
    """The 9 radiance coefficients in the target frame (l_max > 2 truncated, < 2 zero-padded)."""
    rad = np.zeros((9, 3))
    if sh.l_max > 2:
        warnings.warn(f"export: l_max {sh.l_max} truncated to 2 (9 coefficients)", TruncationWarning)
    n = min(9, len(sh.radiance))
    rad[:n] = sh.radiance[:n]
    out = np.empty_like(rad)
    for l, b in enumerate(band_matrices(frame_m, 2)):  # L'(d') = L(M⁻¹ d'): c' = B(M) c
        sl = slice(l * l, (l + 1) ** 2)
        out[sl] = b @ rad[sl]
    return out


def prescaled(rad9: np.ndarray) -> np.ndarray:
    """F_k = E_k A_k: E(n) = Σ F_k P_k(n)."""
    return irradiance_coeffs(rad9) * A[:, None]


def _vec(v) -> list:
    return [float(x) for x in v]


def export(sh: SH, target: str, frame: str | None = None, mirror: str | None = None) -> str:
    """The text of ``target``'s file for these coefficients (see the module table)."""
    if target not in TARGETS:
        raise ValueError(f"export: target must be one of {', '.join(TARGETS)}, got {target!r}")
    frame = frame or DEFAULT_FRAME[target]
    m = frame_matrix(frame, mirror)
    rad = nine(sh, m)
    f = prescaled(rad)
    note = {"generator": "shbake", "frame": frame + (f"+mirror-{mirror}" if mirror else ""),
            "source_frame": sh.frame}
    if target == "gltf":
        e = irradiance_coeffs(rad)
        light = {"name": "shbake", "intensity": 1.0, "rotation": [0.0, 0.0, 0.0, 1.0],
                 "irradianceCoefficients": [_vec(r) for r in e],
                 "extras": dict(note, normalization=(
                     "irradianceCoefficients are irradiance E_lm = A_l L_lm in the real "
                     "orthonormal SH basis with the Condon-Shortley phase (Y_1,-1 = "
                     "-0.488603 y), order L00, L1-1, L10, L11, L2-2, L2-1, L20, L21, L22: "
                     "E(n) = sum c_k Y_k(n); diffuse radiance = albedo * E / pi"),
                     missing="specularImages/specularImageSize (required by the extension) are "
                             "not produced by shbake")}
        return json.dumps({"extensions": {"EXT_lights_image_based": {"lights": [light]}}}, indent=1) + "\n"
    if target == "threejs":
        t = rad * CS_SIGN[:, None]
        return json.dumps({"type": "LightProbe", "intensity": 1.0, "sh": [float(v) for v in t.ravel()],
                           "shbake": dict(note, normalization=(
                               "SphericalHarmonics3 coefficients (radiance, three.js basis without "
                               "Condon-Shortley phase); use new SphericalHarmonics3().fromArray(sh)"))},
                          indent=1) + "\n"
    if target == "babylon":
        p = f / math.pi
        poly = {"x": p[3], "y": p[1], "z": p[2], "xx": p[0] - p[6] + p[8], "yy": p[0] - p[6] - p[8],
                "zz": p[0] + 2 * p[6], "xy": p[4], "yz": p[5], "zx": p[7]}
        order = ("x", "y", "z", "xx", "yy", "zz", "yz", "zx", "xy")  # SphericalPolynomial.FromArray
        return json.dumps({**{k: _vec(v) for k, v in poly.items()},
                           "fromArray": [_vec(poly[k]) for k in order],
                           "shbake": dict(note, normalization=(
                               "SphericalPolynomial evaluating E(n)/pi (Babylon multiplies it by the "
                               "albedo); fromArray is in SphericalPolynomial.FromArray order"))},
                          indent=1) + "\n"
    if target == "filament":
        return "".join(f"({v[0]:.9f}, {v[1]:.9f}, {v[2]:.9f}); // {NAMES[k]}, irradiance, pre-scaled base\n"
                       for k, v in enumerate(f / math.pi))
    if target == "unity":
        u = (f / math.pi).T  # sh[channel, k]
        vectors = {}
        for c, ch in enumerate("rgb"):
            vectors[f"unity_SHA{ch}"] = [u[c, 3], u[c, 1], u[c, 2], u[c, 0] - u[c, 6]]
            vectors[f"unity_SHB{ch}"] = [u[c, 4], u[c, 5], 3 * u[c, 6], u[c, 7]]
        vectors["unity_SHC"] = [u[0, 8], u[1, 8], u[2, 8], 1.0]
        return json.dumps({"sh": [_vec(r) for r in u],
                           "shaderVectors": {k: _vec(v) for k, v in vectors.items()},
                           "shbake": dict(note, normalization=(
                               "SphericalHarmonicsL2 sh[channel, k] as ShadeSH9 sums them: "
                               "E(n)/pi, Unity's left-handed frame"))}, indent=1) + "\n"
    vec = "vec3" if target == "glsl" else "float3"
    terms = ["", " * n.y", " * n.z", " * n.x", " * (n.x * n.y)", " * (n.y * n.z)",
             " * (3.0 * n.z * n.z - 1.0)", " * (n.x * n.z)", " * (n.x * n.x - n.y * n.y)"]
    body = "\n         + ".join(f"{vec}({v[0]:.9g}, {v[1]:.9g}, {v[2]:.9g}){terms[k]}"
                                 for k, v in enumerate(f))
    return (f"// shbake: irradiance E(n) = integral of L max(0, n.w) dw (frame {note['frame']});\n"
            f"// n must be unit length; a Lambertian surface shows albedo * E / pi.\n"
            f"{vec} shbake_irradiance({vec} n) {{\n    return {body};\n}}\n")


def write(sh: SH, target: str, path, frame: str | None = None, mirror: str | None = None) -> None:
    from .atomic import write_text

    write_text(path, export(sh, target, frame, mirror))

"""Shader snippets: ``glsl`` and ``hlsl``, one function returning E(n) with the coefficients baked in.

=========  ========  ==========================================================================
target     frame     what is written
=========  ========  ==========================================================================
glsl/hlsl  y-up      ``vec3 shbake_irradiance(vec3 n)`` / ``float3 ...``: E(n) with F_k baked in
=========  ========  ==========================================================================

The function is Σ_k F_k P_k(n) (:func:`shbake.export.core.prescaled`, Green's polynomial form),
plus one term ``E⊥ max(dot(n, s), 0)`` per light; its reference evaluator reads the vectors
back from the text.  The two languages differ only in the vector type.
"""

from __future__ import annotations

import re

import numpy as np

from .core import Target, _lights_eval, _polys, prescaled, register

_TERMS = ["", " * n.y", " * n.z", " * n.x", " * (n.x * n.y)", " * (n.y * n.z)",
          " * (3.0 * n.z * n.z - 1.0)", " * (n.x * n.z)", " * (n.x * n.x - n.y * n.y)"]
_LIGHTS = "one added term per light, `E⊥ * max(dot(n, s), 0.0)`"


def writer(vec: str):
    """The writer of the snippet in a language whose 3-vector type is ``vec``."""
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


def evaluate(text, n):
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


GLSL = register(Target("glsl", "y-up", ".glsl", "`vec3 shbake_irradiance(vec3 n)` returning E(n) "
                       "with the coefficients baked in", writer("vec3"), evaluate, lights=_LIGHTS))
HLSL = register(Target("hlsl", "y-up", ".hlsl", "`float3 shbake_irradiance(float3 n)` returning E(n)",
                       writer("float3"), evaluate, lights=_LIGHTS))

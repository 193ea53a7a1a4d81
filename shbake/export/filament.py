"""Filament: ``sh.txt`` as ``cmgen --sh-shader`` writes it.

=========  ========  ==========================================================================
target     frame     what is written
=========  ========  ==========================================================================
filament   y-up      ``sh.txt`` as ``cmgen --sh-shader`` writes it: 9 lines ``(r, g, b); // L00,
                     irradiance, pre-scaled base``, F_k / π (the shader's
                     Irradiance_SphericalHarmonics sums F_k P_k(n) and multiplies by the albedo)
=========  ========  ==========================================================================

Read, not run (cmgen is a native tool): cmgen.cpp and ibl/CubemapUtils.cpp for the placement
(equirectangularToCubemap, then mirrorCubemap by default), the shader's
``Irradiance_SphericalHarmonics`` for the reference evaluator.  A light is one comment line
after the 9, the ``LightManager::Type::SUN`` builder call that places it.
"""

from __future__ import annotations

import math
import re

import numpy as np

from .core import MIRROR_X, NAMES, Placement, Target, _lights_eval, _polys, _split, prescaled, register

_LIGHT = re.compile(r"^// shbake light \d+: .*\.direction\(\{([^}]*)\}\)\.color\(\{([^}]*)\}\)"
                    r"\.intensity\(([^)]*)\)", re.M)


def write(rad, note, ctx=None, lights=()):
    """The 9 pre-scaled lines, then one SUN builder line per light."""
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


def evaluate(text, n):
    """Filament's Irradiance_SphericalHarmonics (without its final max(..., 0)) × π."""
    f = np.array([[float(v) for v in re.match(r"\(([^)]*)\);", ln).group(1).split(",")]
                  for ln in text.splitlines() if ln.startswith("(")])
    rows = [(-np.array([float(v) for v in d.split(",")]), [float(v) for v in c.split(",")], float(i))
            for d, c, i in _LIGHT.findall(text)]
    return _lights_eval(rows, n) + math.pi * (_polys(n) @ f)


TARGET = register(Target(
    "filament", "y-up", ".txt", "`sh.txt` as `cmgen --sh-shader` writes it: 9 lines "
    "`(r, g, b); // L00, irradiance, pre-scaled base`, E_k·A_k/π", write, evaluate,
    placements={  # read, not run: cmgen is a native tool
        "latlong": Placement(np.eye(3), "Filament (cmgen's cubemap, mirrored by cmgen's "
                             "default)", "read: cmgen.cpp and ibl/CubemapUtils.cpp "
                             "(equirectangularToCubemap, then mirrorCubemap)"),
        "cube": Placement(MIRROR_X, "Filament (cmgen's cubemap, mirrored by cmgen's default)",
                          "read: cmgen.cpp (mirrorCubemap: N -> (-N.x, N.y, N.z))")},
    lights="a `// shbake light k:` line per light after the 9: the `LightManager::Type::SUN` builder call, `direction` −s, linear `color`, `intensity` in lux (Fd_Lambert is 1/π)"))

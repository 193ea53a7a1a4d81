"""The same lights from one map in every layout (``shbake.lights`` on each layout's texels).

One synthetic sky, made here: a soft gradient, a compact Gaussian sun (σ = 0.05 rad) and, 85°
away, a tiny glint whose peak is 1.5× the sun's on a texel centre of the source but which holds
~9 % of the sun's energy.  Before the peaks were scored (:data:`shbake.lights.PEAKS`) the
hottest texel alone chose the candidate: the glint in the lat-long (0 lights kept), the sun in
the coarser layouts, which average the glint away (the ``studio.exr`` → hcross bug: its four
lamps peak within 10 % of each other).

The reference is the map's own sun: its direction, and E⊥ = ∫ P e^{(cos θ - 1)/σ²} dω =
2π P σ² (1 - e^{-2/σ²}) per channel.  Tolerances: the direction within one texel pitch of the
coarsest layout (√ of its largest texel solid angle, 3.7°; measured ≤ 0.1°), E⊥ within 3 %
(the resampling and the cap's fill; measured ≤ 1.6 %).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import shbake
from shbake.conventions import latlong_directions

from helpers import write_exr

SUN = np.array([0.45, 0.62, -0.64]) / np.linalg.norm([0.45, 0.62, -0.64])
SIGMA, POWER, COLOUR = 0.05, 400.0, np.array([1.0, 0.9, 0.75])
#: (layout, size) of each conversion: ~3.6° texels, about twice the source's pitch.
TARGETS = [("hcross", 32), ("vcross", 32), ("faces", 32), ("strip", 32), ("angular", 96)]
FACES = ("px", "nx", "py", "ny", "pz", "nz")


@pytest.fixture(scope="module")
def sky(tmp_path_factory):
    """The source lat-long map (128 rows) and its conversions, as bake() sources."""
    root = tmp_path_factory.mktemp("lights_layouts")
    d = latlong_directions(256, 128)
    glint = d[40, 200]  # a texel centre: the glint's full peak is in the source
    img = ((0.3 + 0.25 * d[..., 1:2]) * np.array([0.6, 0.8, 1.0])
           + POWER * np.exp((d @ SUN - 1.0) / SIGMA ** 2)[..., None] * COLOUR
           + 1.5 * POWER * np.exp((d @ glint - 1.0) / 0.012 ** 2)[..., None])
    src = write_exr(root / "sky.exr", {"RGB": img.astype(np.float32)})
    out = {"latlong": src}
    for name, size in TARGETS:
        path = root / (name if name == "faces" else f"{name}.exr")
        shbake.convert(src, name, path, size=size)
        out[name] = [str(path / f"{f}.exr") for f in FACES] if name == "faces" else str(path)
    return out


def test_one_sun_in_every_layout(sky):
    true_e = 2 * math.pi * POWER * SIGMA ** 2 * (1 - math.exp(-2 / SIGMA ** 2)) * COLOUR
    coarsest = 0.0
    found = {}
    for name, source in sky.items():
        env = shbake.load(source, layout=name)
        omega = env.texels()[1]
        coarsest = max(coarsest, math.sqrt(float(omega.max())))
        sh = shbake.bake(env, lights=1)
        assert len(sh.lights) == 1, name
        found[name] = sh.lights[0]
    for name, light in found.items():
        angle = math.acos(min(1.0, float(light.direction @ SUN)))
        assert angle < coarsest, (name, math.degrees(angle))
        np.testing.assert_allclose(light.irradiance, true_e, rtol=0.03, err_msg=name)


def test_light_radius_is_degrees_in_api_and_json(sky, tmp_path):
    """One unit: ``Light.radius_deg`` is the JSON's ``radius_deg`` (a file's key is unchanged,
    so files written before the field was renamed read back the same)."""
    sh = shbake.bake(sky["latlong"], lights=1)
    light = sh.lights[0]
    assert 1.0 < light.radius_deg <= 20.0  # the caps are at most 20° (shbake.lights.MAX_RADIUS)
    path = tmp_path / "sun.json"
    shbake.write_json(sh, path)
    row = json.loads(path.read_text())["lights"][0]
    assert row["radius_deg"] == pytest.approx(light.radius_deg, rel=1e-12)
    assert shbake.read_json(path).lights[0].radius_deg == pytest.approx(light.radius_deg, rel=1e-12)

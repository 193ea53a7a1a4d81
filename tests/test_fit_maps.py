"""shbake.fit under maps with the character of real HDRIs, against shbake's exact bake.

A floating diffuse sphere (tests/test_fit.py's: radius 1, albedo 0.8, 0.7, 0.6) seen from six
sides, 64x64 at 64 spp (Mitsuba, fixed seeds), lit by three maps the test makes itself (a fresh
clone has no HDRI library), each with what makes a real map hard for a 9-coefficient fit:

* ``overcast``: a bright sky over a dark ground, broken by a canopy of sharp-edged gaps (the
  bands far above l_max that a real forest map has);
* ``sunrise``: a low sun (σ = 1.5°) of peak 3e4 over a dim orange sky and a darker ground: a
  dynamic range near 10⁶, where 9 coefficients ring and go negative;
* ``studio``: a dark room lit by four soft lights of unequal power and colour.

None is band-limited, so the images hold bands above l_max = 2.  A diffuse sphere filters them
(Â_4/Â_0 = 1/24) but does not remove them, and the fitted pixels do not cover the normals
evenly, so some of them alias into the nine fitted coefficients: that, not noise, is what the
1% bound is about.  Bound (asked of the fit): every fitted irradiance coefficient E_lm (l <= 2)
within 1% of |E00| of the exact bake of the map.  Measured over three sets of seeds: overcast
0.09-0.17%, sunrise 0.28-0.42%, studio 0.20-0.41% (standard errors 0.07-0.18%), and 0.20-0.33%
on three real CC0 maps (forest, sunrise, studio; docs/validation.md).  Each map's test takes
about a second.
"""

import math

import numpy as np
import pytest

import shbake
from shbake.conventions import latlong_directions
from shbake.irradiance import a_hat_per_index
from tests.test_fit import VIEWS, make_views

SIZE, SPP = 64, 64
HEIGHT = 256  # the maps' rows (512 x 256)


def _lobe(d, s, sigma):
    s = np.asarray(s, float) / np.linalg.norm(s)
    return np.exp((d @ s - 1.0) / sigma ** 2)


def overcast(height: int = HEIGHT) -> np.ndarray:
    """Sky 1 + 2y above, ground 0.15 below; the sky seen through gaps of a canopy: 40 plane
    waves of random direction and frequency 6-20 (seed 7), thresholded, pass 30% where they
    are dark (leaves) and all where they are bright (gaps)."""
    d = latlong_directions(2 * height, height)
    rng = np.random.default_rng(7)
    k = rng.normal(size=(40, 3))
    k *= (rng.uniform(6, 20, 40) / np.linalg.norm(k, axis=1))[:, None]
    wave = np.cos(d @ k.T + rng.uniform(0, 2 * math.pi, 40)).sum(-1)
    canopy = np.where(wave > 0.0, 1.0, 0.3)
    y = d[..., 1]
    sky = np.where(y > 0, (1 + 2 * y) * np.where(y > 0.15, canopy, 1.0), 0.15)
    return np.ascontiguousarray(sky[..., None] * np.array([0.85, 0.95, 1.0]), np.float32)


def sunrise(height: int = HEIGHT) -> np.ndarray:
    """A sun 5° above the horizon, σ = 1.5°, peak 3e4, over a sky 0.05 + 0.3y (orange) and a
    ground 0.03."""
    d = latlong_directions(2 * height, height)
    y = d[..., 1]
    sky = np.where(y > 0, 0.05 + 0.3 * y, 0.03)[..., None] * np.array([1.0, 0.7, 0.45])
    s = (math.cos(math.radians(5)), math.sin(math.radians(5)), 0.3)
    sun = 3e4 * _lobe(d, s, math.radians(1.5))[..., None] * np.array([1.0, 0.8, 0.55])
    return np.ascontiguousarray(sky + sun, np.float32)


def studio(height: int = HEIGHT) -> np.ndarray:
    """A dark room (0.02, floor 0.01) with four soft lights (σ 4-12°) of power 5-40."""
    d = latlong_directions(2 * height, height)
    img = np.where(d[..., 1:2] > 0, 0.02, 0.01) * np.ones(3)
    for s, sigma, power, rgb in (((0.2, 0.9, 0.4), 12, 5.0, (1.0, 1.0, 1.0)),
                                 ((-0.8, 0.3, 0.5), 6, 40.0, (1.0, 0.9, 0.8)),
                                 ((0.7, 0.2, -0.6), 8, 20.0, (0.8, 0.9, 1.0)),
                                 ((-0.1, 0.4, -0.9), 4, 30.0, (1.0, 0.95, 0.9))):
        img = img + power * _lobe(d, s, math.radians(sigma))[..., None] * np.array(rgb)
    return np.ascontiguousarray(img, np.float32)


MAPS = {"overcast": overcast, "sunrise": sunrise, "studio": studio}


@pytest.mark.parametrize("name", list(MAPS))
def test_six_views_under_a_hard_map_match_its_exact_bake(name, tmp_path):
    env = MAPS[name]()
    seed = 1000 + 100 * list(MAPS).index(name)
    scene, sky, paths = make_views(str(tmp_path), list(VIEWS), spp=SPP, seed=seed, size=SIZE,
                                   env=env)
    ref = shbake.bake(sky, l_max=2)
    r = shbake.fit(scene, paths, l_max=2, passes=4, seed=7)
    e00 = np.abs(ref.irradiance[0])
    err = np.abs(r.sh.irradiance - ref.irradiance).max(axis=0) / e00
    se = (r.sh.std_error * a_hat_per_index(2)[:, None]).max(axis=0) / e00
    print(f"{name}: max |E_fit - E_bake| / |E00| {err.round(4)}, max se / |E00| {se.round(4)}")
    assert (err <= 0.01).all(), err
    assert r.unconstrained == () and r.noise_limited == (0, 0, 0)

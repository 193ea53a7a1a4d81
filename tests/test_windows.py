"""Deringing windows (shbake.windows): their definitions, per-band scaling that commutes with
rotation, and ``auto``, the weakest Sloan window whose E is nowhere negative (the minimum found
by the diagnostics, which tests/test_diagnostics.py checks against brute force)."""

import numpy as np
import pytest

import shbake
from shbake import windows
from shbake.conventions import per_index
from tests.helpers import sun_over_dark_ground


@pytest.fixture(scope="module")
def sunny():
    return sun_over_dark_ground(32)


def test_unwindowed_sun_map_goes_negative_and_auto_does_not(sunny):
    raw = shbake.bake(sunny, l_max=2)
    assert min(raw.diagnostics.min_irradiance) < 0
    auto = shbake.bake(sunny, l_max=2, window="auto")
    assert min(auto.diagnostics.min_irradiance) >= -1e-9
    lam = auto.diagnostics.window.lambda_
    # the weakest: 3 % less smoothing is negative again
    weaker = shbake.bake(sunny, l_max=2, window=f"sloan:{0.97 * lam}")
    assert min(weaker.diagnostics.min_irradiance) < 0
    # any l_max, not only 3 bands
    for l in (4, 6):
        a = shbake.bake(sunny, l_max=l, window="auto")
        assert min(a.diagnostics.min_irradiance) >= -1e-9


def test_window_definitions():
    l = np.arange(5)
    assert np.allclose(windows.window_weights("hann", 4), 0.5 * (1 + np.cos(np.pi * l / 5)))
    assert np.allclose(windows.window_weights("lanczos", 4)[1:], np.sin(np.pi * l[1:] / 5) / (np.pi * l[1:] / 5))
    assert np.allclose(windows.window_weights("sloan:0.5", 4), 1 / (1 + 0.5 * l ** 2 * (l + 1) ** 2))
    assert np.array_equal(windows.window_weights("none", 4), np.ones(5))
    for bad in ("sloan:-1", "sloan:x", "gauss"):
        with pytest.raises(ValueError, match="window"):
            windows.window_weights(bad, 2)


def test_window_is_per_band_and_commutes_with_rotation(sunny):
    """Windows scale whole bands, so windowing and rotating commute."""
    raw = shbake.bake(sunny, l_max=4, diagnostics=False)
    w = per_index(windows.window_weights("lanczos", 4))[:, None]
    r = shbake.axis_angle([0.3, 1, 0.2], 71)
    a = shbake.SH(radiance=raw.radiance * w).rotated(r).radiance
    b = raw.rotated(r).radiance * w
    assert np.allclose(a, b, atol=1e-12)
    hann = shbake.bake(sunny, l_max=4, window="hann")
    assert np.allclose(hann.radiance, raw.radiance * per_index(windows.window_weights("hann", 4))[:, None])

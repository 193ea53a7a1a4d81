"""The built-in default lighting (shbake.sky): Mitsuba's sunsky as a lat-long map, black below
the horizon, its sun where it was asked for, the same every time."""

import numpy as np

from shbake import conventions as cv


def test_default_sky():
    from shbake.sky import DEFAULT, default_sky

    env = default_sky()
    img = env.image
    assert img.shape == (DEFAULT["height"], DEFAULT["width"], 3)
    d = cv.latlong_directions(DEFAULT["width"], DEFAULT["height"])
    assert np.all(img[d[..., 1] < -1e-3] == 0)  # Mitsuba's sunsky is black below the horizon
    assert img[d[..., 1] > 0.05].min() > 0
    # the sun: the brightest texel lies within a texel of the requested direction
    j, i = np.unravel_index(img.sum(-1).argmax(), img.shape[:2])
    sun = np.array(env.source.sun_direction)
    assert np.degrees(np.arccos(d[j, i] @ sun)) < 1.0
    assert img[j, i].max() > 100 * np.median(img[d[..., 1] > 0.05])
    assert np.array_equal(default_sky().image, img)  # deterministic

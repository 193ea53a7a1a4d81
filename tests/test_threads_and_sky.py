"""Concurrent use of the API, and the built-in default sky."""

import threading

import numpy as np

import shbake
from shbake import conventions as cv


def test_four_threads_get_correct_results(rng):
    """Dr.Jit gives wrong symbolic sums when threads record kernels at once; shbake serializes."""
    maps = [rng.uniform(0, 1, (32, 64, 3)).astype(np.float32) * (k + 1) for k in range(4)]
    ref = [shbake.bake(m, l_max=4).radiance for m in maps]
    got = [[None] * 5 for _ in maps]

    def work(k):
        for r in range(5):
            got[k][r] = shbake.bake(maps[k], l_max=4).radiance

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for k in range(4):
        for r in range(5):
            assert np.array_equal(got[k][r], ref[k])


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

"""Image regression for pytest: compare a render against a stored reference, with a tolerance
derived from the Monte-Carlo noise recorded in that reference.

Use it from your own tests by adding ``pytest_plugins = ["shbake.testing"]`` to a conftest.py,
then::

    def test_my_render(image_regression):
        img, noise = measure_noise(render, passes=4)   # render(seed) -> (H, W, 3)
        image_regression(img, "references/my_render.exr", noise=noise)

* The reference is an EXR (half float, ZIP) whose header attribute ``shbake_noise_rel_rmse``
  records its own noise (relative RMSE on luminance, as ``shbake compare`` measures it;
  :mod:`shbake.imagediff` defines it), so ``shbake diff`` judges it with its noise too.
* A relative reference path is relative to the test file's folder, not the working folder:
  the test finds its reference wherever pytest is run from.
* :func:`measure_noise` renders independent passes with their own seeds and returns their
  mean and its noise (:func:`shbake.imagediff.noise_from_passes`).
* Two independent renders of the same thing differ by ``sqrt(n_img² + n_ref²)`` in relative
  RMSE; the check passes when the measured difference is at most ``factor`` (default 1.3) times
  that, plus ``floor`` (default 1e-3, half-float rounding of the stored reference).
* A global shift (a few % brighter) hides in that RMSE when the renders are noisy, so the mean
  relative difference is tested too: per-pixel noise averages out over N pixels, and the check
  allows ``z`` (default 5) standard errors ``sqrt(n_img² + n_ref²) / √N``, plus ``floor``.
* ``systematic``: an error the image is allowed that does not average out (an approximation's
  measured error budget, e.g. interpolation plus truncation), added to both limits as it is.
* On failure the actual image and the difference are written next to the failing test's output
  (its ``tmp_path``) and named in the assertion message.
* References are regenerated only on request, never by default: ``pytest --shbake-regenerate``
  (or ``SHBAKE_REGENERATE=1``) writes the current image, with its noise, as the new reference
  (creating its folder if need be).
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from .atomic import make_folder
from .color import luminance
from .exr import read_exr, write_exr
from .errors import InputError, UsageError
from .imagediff import NOISE_KEY, metric, noise_attributes, noise_from_passes, recorded_noise


def read_reference(path) -> tuple[np.ndarray, float]:
    """(image, recorded noise) of a stored reference."""
    image = read_exr(path)
    noise = recorded_noise(image)
    if noise is None:
        raise InputError(f"{path}: not a shbake reference (no '{NOISE_KEY}' attribute)")
    return image.pixels, noise


def write_reference(path, image: np.ndarray, noise: float) -> None:
    """Store a reference: half-float ZIP EXR with its noise in the header (atomic); its folder
    is created if missing."""
    folder = os.path.dirname(os.path.abspath(os.fspath(path)))
    make_folder(folder)
    write_exr(path, np.asarray(image, np.float32), pixel_type="float16",
              attributes=noise_attributes(noise))


def measure_noise(render, passes: int = 4, seed: int = 0, mask=None) -> tuple[np.ndarray, float]:
    """Render ``passes`` independent passes, ``render(seed)``, ``render(seed + 1)``, ... (each
    an (H, W, 3) image), and return (their mean, the noise of that mean): the image to store
    as a reference and the noise to record with it (:func:`noise_from_passes`: relative RMS
    on luminance over ``mask``; one pass is √passes times as noisy)."""
    if isinstance(passes, bool) or not isinstance(passes, int) or passes < 2:
        raise UsageError(f"measure_noise(): passes must be an integer >= 2, got {passes!r}")
    images = np.stack([np.asarray(render(seed + k), np.float32)[..., :3] for k in range(passes)])
    return images.mean(axis=0), noise_from_passes(images, mask)


def assert_image_matches(image, reference, *, noise: float | None = None, mask=None,
                         factor: float = 1.3, z: float = 5.0, floor: float = 1e-3,
                         systematic: float = 0.0, output_dir=None,
                         regenerate: bool = False) -> float:
    """Assert ``image`` matches the stored ``reference`` within its noise (module docstring).

    ``noise``: the image's own noise_rel_rmse (default: the reference's).  Returns the measured
    relative RMSE.  With ``regenerate`` the image (and ``noise``) becomes the reference.
    """
    reference = os.fspath(reference)
    if regenerate:
        if noise is None:
            raise UsageError("assert_image_matches(): regenerating needs the image's noise")
        write_reference(reference, image, noise)
        return 0.0
    if not os.path.exists(reference):
        pytest.fail(f"{reference}: no stored reference; create it with --shbake-regenerate")
    ref, ref_noise = read_reference(reference)
    img = np.asarray(image, np.float32)
    value = metric(img, ref, "rel-rmse", mask)
    expected = math.hypot(ref_noise, ref_noise if noise is None else noise)
    tol = factor * expected + systematic + floor
    m = np.ones(img.shape[:2], bool) if mask is None else np.asarray(mask, bool)
    la, lb = luminance(img)[m], luminance(ref)[m]
    bias = float((la.mean() - lb.mean()) / lb.mean())
    bias_tol = z * expected / math.sqrt(m.sum()) + systematic + floor
    problems = []
    if value > tol:
        problems.append(f"rel-rmse {value:.4g} > tolerance {tol:.4g} ({factor} x noise "
                        f"{expected:.4g} + systematic {systematic:.4g} + {floor})")
    if abs(bias) > bias_tol:
        problems.append(f"mean relative difference {bias:+.4g} beyond {bias_tol:.4g} ({z} "
                        f"standard errors + systematic {systematic:.4g} + {floor})")
    if problems:
        where = ""
        if output_dir is not None:
            stem = os.path.splitext(os.path.basename(reference))[0]
            actual = os.path.join(os.fspath(output_dir), f"{stem}.actual.exr")
            diff = os.path.join(os.fspath(output_dir), f"{stem}.diff.exr")
            write_exr(actual, img)
            write_exr(diff, img - ref)
            where = f"; wrote {actual} and {diff}"
        raise AssertionError(f"{reference}: {'; '.join(problems)}{where}")
    return value


def pytest_addoption(parser):
    parser.addoption("--shbake-regenerate", action="store_true", default=False,
                     help="write images compared by image_regression as their new references")


@pytest.fixture
def image_regression(request, tmp_path):
    """``image_regression(image, reference_path, noise=..., mask=...)``: see the module doc (a
    relative ``reference_path`` is relative to the test file's folder)."""
    regen = bool(request.config.getoption("--shbake-regenerate")) or \
        os.environ.get("SHBAKE_REGENERATE") == "1"
    here = os.path.dirname(os.fspath(request.path))

    def check(image, reference, **kwargs):
        kwargs.setdefault("output_dir", tmp_path)
        kwargs.setdefault("regenerate", regen)
        return assert_image_matches(image, os.path.join(here, os.fspath(reference)), **kwargs)

    return check

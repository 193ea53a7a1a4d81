"""``bake()``: lighting in, SH coefficients out."""

from __future__ import annotations

import os

import numpy as np

from . import conventions as cv
from .envmap import LatLong, from_array, read_exr
from .errors import InputError
from .project import project_latlong
from .result import SH


def load(source) -> LatLong:
    """A decoded lat-long map from a path, an (H, W, 3) array, a LatLong, or None (default sky)."""
    if source is None:
        from .sky import default_sky

        return default_sky()
    if isinstance(source, LatLong):
        return source
    if isinstance(source, (str, os.PathLike)):
        return read_exr(source)
    if isinstance(source, np.ndarray) or hasattr(source, "__array__"):
        return from_array(np.asarray(source))
    raise TypeError(f"bake(): source must be a path, an (H, W, 3) array or None, "
                    f"got {type(source).__name__}")


def _check_finite(env: LatLong, coeffs: np.ndarray) -> None:
    """Refuse NaN/Inf pixels, found for free: a single one makes the coefficients non-finite."""
    if np.isfinite(coeffs).all():
        return
    bad = ~np.isfinite(env.image)
    first = np.argwhere(bad)[0]
    where = env.source.get("path") or env.source.get("array") or "map"
    raise InputError(f"{where}: {int(bad.sum())} non-finite (NaN or Inf) pixel values, first at "
                     f"row {first[0]}, column {first[1]}")


def bake(source=None, l_max: int = 2) -> SH:
    """Project lighting onto real SH up to ``l_max`` exactly (see :mod:`shbake.project`).

    ``source``: a lat-long EXR path, an (H, W, 3) float array in Mitsuba's envmap mapping
    (:mod:`shbake.conventions`), a :class:`~shbake.envmap.LatLong`, or None for the built-in
    default sky.  Returns a frozen :class:`~shbake.result.SH`.
    """
    l_max = cv.check_l_max(l_max, "bake()")
    env = load(source)
    coeffs = project_latlong(env.image, l_max)
    _check_finite(env, coeffs)
    return SH(radiance=coeffs, source=dict(env.source, projection="exact-bilinear"))

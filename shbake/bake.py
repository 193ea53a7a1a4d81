"""``bake()``: lighting in, SH coefficients out."""

from __future__ import annotations

import dataclasses
import os
import warnings

import numpy as np

from . import conventions as cv
from .envmap import LatLong, from_array, read_exr
from .errors import InputError
from .irradiance import a_hat_per_index
from .project import project_latlong
from .result import SH


class NegativePixelsWarning(UserWarning):
    """The map has negative pixel values (kept unless clamp_negative)."""


NAN_POLICIES = ("refuse", "zero")


def load(source, layer: str | None = None, max_pixels: int | None = None) -> LatLong:
    """A decoded lat-long map from a path, an (H, W, 3) array, a LatLong, or None (default sky)."""
    if source is None:
        from .sky import default_sky

        return default_sky()
    if isinstance(source, LatLong):
        return source
    if isinstance(source, (str, os.PathLike)):
        return read_exr(source, layer=layer, max_pixels_=max_pixels)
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


def condition(env: LatLong, nan: str = "refuse", clamp: float | None = None,
              clamp_negative: bool = False) -> LatLong:
    """Apply the explicit input policies; what they changed is recorded in ``source``.

    * ``nan="zero"`` sets NaN and ±Inf pixel values to 0 (default "refuse": bake() raises).
    * ``clamp=MAX`` limits values (and +Inf) to MAX.
    * negative values are kept, with a :class:`NegativePixelsWarning` and their count, unless
      ``clamp_negative`` sets them to 0.
    """
    if nan not in NAN_POLICIES:
        raise ValueError(f"bake(): nan must be one of {', '.join(NAN_POLICIES)}, got {nan!r}")
    if clamp is not None and not (np.isfinite(clamp) and clamp > 0):
        raise ValueError(f"bake(): clamp must be a positive finite number, got {clamp!r}")
    img, src = env.image, dict(env.source)
    src["input_policy"] = {"nan": nan, "clamp": clamp, "clamp_negative": bool(clamp_negative)}
    if nan == "zero":
        bad = ~np.isfinite(img)
        src["nonfinite_zeroed"] = int(bad.sum())
        if src["nonfinite_zeroed"]:
            img = np.where(bad, np.float32(0), img)
    if clamp is not None:
        over = img > clamp
        src["clamped_above"] = int(over.sum())
        if src["clamped_above"]:
            img = np.minimum(img, np.float32(clamp))
    if img.min(initial=0.0) < 0:  # one fast reduction; count only when there is something
        neg = sum(int(np.count_nonzero(img[r:r + 256] < 0)) for r in range(0, img.shape[0], 256))
        where = src.get("path") or src.get("array") or "map"
        if clamp_negative:
            src["negative_clamped"] = neg
            img = np.maximum(img, np.float32(0))
        else:
            src["negative_pixels"] = neg
            warnings.warn(f"{where}: {neg} negative pixel values kept (--clamp-negative / "
                          f"clamp_negative=True sets them to 0)", NegativePixelsWarning, stacklevel=3)
    return dataclasses.replace(env, image=np.ascontiguousarray(img), source=src)


def bake(source=None, l_max: int = 2, *, window: str = "none", layer: str | None = None,
         nan: str = "refuse", clamp: float | None = None, clamp_negative: bool = False,
         max_pixels: int | None = None, diagnostics: bool = True) -> SH:
    """Project lighting onto real SH up to ``l_max`` exactly (see :mod:`shbake.project`).

    ``source``: a lat-long EXR path, an (H, W, 3) float array in Mitsuba's envmap mapping
    (:mod:`shbake.conventions`), a :class:`~shbake.envmap.LatLong`, or None for the built-in
    default sky.  ``layer`` picks an EXR layer; ``nan``, ``clamp``, ``clamp_negative`` are the
    input policies of :func:`condition`; ``max_pixels`` overrides the pixel limit.  ``window``:
    none, hann, lanczos, sloan:<λ> or auto (:mod:`shbake.window`).  With ``diagnostics`` the
    map is projected once to l_high = max(8, 2·l_max + 4) and the result is its exact prefix, so
    the truncation error is predicted at no second pass.  Returns a frozen
    :class:`~shbake.result.SH`.
    """
    from . import window as win

    l_max = cv.check_l_max(l_max, "bake()")
    if window not in ("none", "hann", "lanczos", "auto") and not str(window).startswith("sloan:"):
        raise ValueError(f"bake(): window must be one of {', '.join(win.WINDOWS)}, got {window!r}")
    env = condition(load(source, layer, max_pixels), nan, clamp, clamp_negative)
    need_high = diagnostics or window != "none"
    high = project_latlong(env.image, win.diagnostic_order(l_max) if need_high else l_max)
    _check_finite(env, high)
    coeffs = high[: cv.n_coeffs(l_max)]
    diag, info = None, None
    if window != "none":
        lam = win.auto_lambda(coeffs) if window == "auto" else None
        spec = f"sloan:{lam:.6g}" if window == "auto" else window
        weights = win.window_weights(spec, l_max)
        info = {"type": window, "spec": spec, "weights": [float(w) for w in weights],
                "cost_rel_rmse": win.window_cost(high, l_max, weights)}
        if lam is not None:
            info["lambda"] = lam
        coeffs = coeffs * win.per_index(weights)[:, None]
    if diagnostics:
        diag = win.diagnose(high, l_max, None if info is None else np.array(info["weights"]))
        if info is not None:
            raw_e = high[: cv.n_coeffs(l_max)] * a_hat_per_index(l_max)[:, None]
            info["unwindowed_min_irradiance"] = win.minimum(raw_e)[0]  # the minimum alone
    return SH(radiance=coeffs, source=dict(env.source, projection="exact-bilinear"),
              diagnostics=None if diag is None else dict(diag, window=info or {"type": "none"}))

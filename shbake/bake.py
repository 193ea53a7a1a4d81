"""``bake()``: lighting in, SH coefficients out."""

from __future__ import annotations

import dataclasses
import os
import warnings

import numpy as np

from . import conventions as cv
from .envmap import LatLong, from_array
from .errors import InputError
from .irradiance import a_hat_per_index
from .result import SH


class NegativePixelsWarning(UserWarning):
    """The map has negative pixel values (kept unless clamp_negative)."""


NAN_POLICIES = ("refuse", "zero")


def load(source, layer: str | None = None, max_pixels: int | None = None, layout: str = "auto",
         flip: bool = False):
    """A decoded environment (LatLong, CubeMap or AngularMap, :mod:`shbake.layouts`) from a
    path (six paths for ``layout="faces"``), an array ((H, W, 3) image or (6, N, N, 3) faces),
    a decoded environment, or None (default sky)."""
    from . import layouts

    if source is None:
        from .sky import default_sky

        return default_sky()
    if isinstance(source, (LatLong, layouts.CubeMap, layouts.AngularMap)):
        return layouts.flipped(source, flip)
    if isinstance(source, (str, os.PathLike)) or (
            isinstance(source, (list, tuple)) and all(isinstance(p, (str, os.PathLike)) for p in source)):
        return layouts.read(source, layout, layer=layer, max_pixels=max_pixels, flip=flip)
    if isinstance(source, np.ndarray) or hasattr(source, "__array__"):
        arr = np.asarray(source)
        if layout == "auto":
            if arr.ndim == 4:
                layout = "faces"
            elif arr.ndim == 3:
                layout = layouts.detect(arr.shape[1], arr.shape[0], "array")
            else:
                return from_array(arr)  # its error message
        env = from_array(arr) if layout == "latlong" else layouts.from_image(arr, layout)
        return layouts.flipped(env, flip)
    raise TypeError(f"bake(): source must be a path (or six, for faces), an (H, W, 3) image, "
                    f"(6, N, N, 3) faces, a decoded environment or None, got {type(source).__name__}")


def _check_finite(env: LatLong, coeffs: np.ndarray) -> None:
    """Refuse NaN/Inf pixels, found for free: a single one makes the coefficients non-finite."""
    if np.isfinite(coeffs).all():
        return
    bad = ~np.isfinite(env.image)
    first = np.argwhere(bad)[0]
    where = env.source.get("path") or env.source.get("array") or "map"
    at = f"row {first[-3]}, column {first[-2]}"
    if bad.ndim == 4:
        at = f"face {cv.CUBE_FACES[first[0]]}, " + at
    raise InputError(f"{where}: {int(bad.sum())} non-finite (NaN or Inf) pixel values, first at {at}")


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
         max_pixels: int | None = None, diagnostics: bool = True, layout: str = "auto",
         flip: bool = False, mirror: str | None = None) -> SH:
    """Project lighting onto real SH up to ``l_max`` exactly (see :mod:`shbake.project` and
    :mod:`shbake.texels`).

    ``source``: an EXR path (six for ``layout="faces"``), an (H, W, 3) float array in Mitsuba's
    envmap mapping (:mod:`shbake.conventions`) or another layout, (6, N, N, 3) cube faces, a
    decoded environment, or None for the built-in default sky.  ``layout``: auto, latlong,
    hcross, vcross, faces, angular (:mod:`shbake.layouts`); ``flip`` reads cube faces bottom
    row first; ``mirror`` ("x", "y", "z") reflects the file's directions.  ``layer`` picks an
    EXR layer; ``nan``, ``clamp``, ``clamp_negative`` are the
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
    from .layouts import mirror as reflect
    from .layouts import project

    if mirror not in (None, "x", "y", "z"):
        raise ValueError(f"bake(): mirror must be x, y or z, got {mirror!r}")
    env = condition(load(source, layer, max_pixels, layout, flip), nan, clamp, clamp_negative)
    need_high = diagnostics or window != "none"
    high = project(env, win.diagnostic_order(l_max) if need_high else l_max)
    _check_finite(env, high)
    if mirror:
        high = reflect(high, mirror)
        env = dataclasses.replace(env, source=dict(env.source, mirror=mirror))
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
    kind = {"latlong": "exact-bilinear"}.get(env.source.get("layout", "latlong"), "exact-texel")
    return SH(radiance=coeffs, source=dict(env.source, projection=kind),
              diagnostics=None if diag is None else dict(diag, window=info or {"type": "none"}))

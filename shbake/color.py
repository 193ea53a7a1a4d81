"""Colour helpers: Rec.709 luminance and chromaticity conversion to linear Rec.709.

* Luminance is Rec.709 Y: ``0.2126 R + 0.7152 G + 0.0722 B`` [1, item 3.2].
* An image in other primaries (an EXR ``chromaticities`` attribute) goes to linear Rec.709 as
  Mitsuba does: RGB_file → XYZ → RGB_709 with OpenEXR's ``RGBtoXYZ`` matrices and **no**
  chromatic adaptation [2] (checked against ``mi.Bitmap`` in ``tests/test_exr.py``).

References
----------
[1] ITU-R BT.709-6, Parameter values for the HDTV standards, 2015.
[2] OpenEXR, ``ImfChromaticities.cpp``: ``RGBtoXYZ`` (primaries scaled so that white has Y = 1).
"""

from __future__ import annotations

import math

import numpy as np

from .errors import InputError

#: Rec.709 / sRGB primaries and D65 white: (xr, yr, xg, yg, xb, yb, xw, yw).
REC709 = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)
#: Largest |x| or |y| accepted in a chromaticities attribute: real primaries lie in [0, 0.9],
#: the widest virtual ones (ACES AP0: y_blue = -0.077) just outside.
CHROMA_RANGE = 2.0
#: Rec.709 luminance weights.
LUMA = np.array([0.2126, 0.7152, 0.0722])


def luminance(img) -> np.ndarray:
    """Rec.709 luminance of RGB values (..., >= 3) → (...,) float64 (alpha ignored)."""
    return np.asarray(img, dtype=np.float64)[..., :3] @ LUMA


def srgb_encode(x) -> np.ndarray:
    """Linear values clipped to [0, 1] and encoded with the sRGB transfer curve (IEC 61966-2-1)."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def luminance_coeffs(c: np.ndarray) -> np.ndarray:
    """Luminance of RGB coefficient sets (N, 3) → (N,): linear, so it commutes with SH."""
    return np.asarray(c, dtype=np.float64) @ LUMA


def check_chromaticities(chroma, where: str) -> tuple:
    """The 8 chromaticity values as floats, or InputError naming the attribute: finite, no
    y of 0 (OpenEXR divides by each y; ACES AP0's blue has y < 0, which is fine), and
    primaries that span a triangle."""
    try:
        vals = tuple(float(c) for c in chroma)
    except (TypeError, ValueError):
        raise InputError(f"{where}: attribute 'chromaticities' is not 8 numbers") from None
    if len(vals) != 8 or not all(math.isfinite(v) for v in vals):
        raise InputError(f"{where}: attribute 'chromaticities' must be 8 finite numbers, got "
                         f"{vals}")
    if max(abs(v) for v in vals) > CHROMA_RANGE:
        raise InputError(f"{where}: attribute 'chromaticities' has coordinates outside "
                         f"[-{CHROMA_RANGE:g}, {CHROMA_RANGE:g}] ({', '.join(f'{v:g}' for v in vals)}): "
                         f"not CIE xy chromaticities")
    if min(abs(v) for v in vals[1::2]) < 1e-9:
        raise InputError(f"{where}: attribute 'chromaticities' has a y of 0 "
                         f"({', '.join(f'{v:g}' for v in vals[1::2])}): not a colour space")
    xr, yr, xg, yg, xb, yb = vals[:6]
    area = (xg - xr) * (yb - yr) - (xb - xr) * (yg - yr)
    if abs(area) < 1e-6:
        raise InputError(f"{where}: attribute 'chromaticities' has collinear primaries "
                         f"({vals[:6]}): not a colour space")
    return vals


def rgb_to_xyz(chroma) -> np.ndarray:
    """OpenEXR's RGBtoXYZ(chromaticities, Y=1): primaries scaled so that white has Y = 1."""
    xr, yr, xg, yg, xb, yb, xw, yw = (float(c) for c in chroma)
    prim = np.array([[xr / yr, xg / yg, xb / yb], [1.0, 1.0, 1.0],
                     [(1 - xr - yr) / yr, (1 - xg - yg) / yg, (1 - xb - yb) / yb]])
    white = np.array([xw / yw, 1.0, (1 - xw - yw) / yw])
    return prim * np.linalg.solve(prim, white)


def chroma_to_rec709(chroma) -> np.ndarray:
    """3×3 matrix taking linear RGB in ``chroma`` primaries to linear Rec.709 (no adaptation)."""
    return np.linalg.solve(rgb_to_xyz(REC709), rgb_to_xyz(chroma))


def is_rec709(chroma) -> bool:
    """Whether ``chroma`` is Rec.709 / sRGB (to 1e-4), i.e. needs no conversion."""
    return bool(np.allclose(np.asarray(chroma, np.float64), REC709, atol=1e-4))

"""PNG previews: 8-bit sRGB pictures of linear images, for a person to look at (the
:mod:`shbake.images` format ``png``; written, never read as lighting).

The tone map, :data:`TONE_MAP`, is written into every preview's text chunk (key
:data:`TEXT_KEY`) with the exposure it used:

1. exposure k = 0.9 / (the 99th percentile of the Rec.709 luminance of the finite pixels),
   k = 1 where that percentile is not positive;
2. each channel v = k · x, with negative and non-finite values set to 0, clipped to [0, 1];
3. sRGB-encoded (IEC 61966-2-1) and rounded to 8 bits: round(255 · srgb(v)).

``sheet.png`` (:mod:`shbake.sheet`) draws with the same exposure rule and curve and is written by
:func:`write_8bit`.
"""

from __future__ import annotations

import numpy as np

from .atomic import atomic_path
from .color import luminance, srgb_encode
from .errors import InputError, UsageError

#: The text chunk's key.
TEXT_KEY = "tonemap"
#: The luminance percentile that maps to :data:`WHITE`.
PERCENTILE = 99.0
WHITE = 0.9
TONE_MAP = (f"linear Rec.709 RGB times exposure k = {WHITE} / (the {PERCENTILE:g}th percentile of "
            f"the finite pixels' Rec.709 luminance; k = 1 if that is not positive); negative and "
            f"non-finite values set to 0; clipped to [0, 1]; sRGB-encoded (IEC 61966-2-1); "
            f"rounded to 8 bits")


def exposure(pixels) -> float:
    """The tone map's exposure k for (..., 3) linear pixels (:data:`TONE_MAP`)."""
    lum = luminance(pixels).ravel()
    lum = lum[np.isfinite(lum)]
    ref = float(np.percentile(lum, PERCENTILE)) if lum.size else 0.0
    return WHITE / ref if ref > 0 else 1.0


def tone_map(pixels, k: float | None = None) -> np.ndarray:
    """(H, W, 3) linear pixels → (H, W, 3) uint8 sRGB by :data:`TONE_MAP` (``k``: the
    exposure, default :func:`exposure`)."""
    img = np.asarray(pixels, dtype=np.float64)
    k = exposure(img) if k is None else k
    v = np.where(np.isfinite(img), np.maximum(img, 0.0), 0.0) * k
    return np.round(255.0 * srgb_encode(v)).astype(np.uint8)


def write_8bit(path, image: np.ndarray, text: dict | None = None) -> None:
    """Write an (H, W, 3) uint8 image as an RGB PNG atomically, with ``text`` chunks."""
    from PIL import Image
    from PIL.PngImagePlugin import PngInfo

    data = np.ascontiguousarray(image, dtype=np.uint8)
    info = PngInfo()
    for key, value in (text or {}).items():
        info.add_text(key, value)
    with atomic_path(path, suffix=".png") as tmp:
        Image.fromarray(data, "RGB").save(tmp, format="PNG", pnginfo=info)


def write(path, pixels, attributes: dict | None = None, pixel_type: str = "float32") -> None:
    """The :mod:`shbake.images` protocol's writer: a tone-mapped preview (``attributes`` and
    ``pixel_type``, an EXR's, do not apply to an 8-bit preview)."""
    img = np.asarray(pixels)
    if img.ndim != 3 or img.shape[2] != 3:
        raise UsageError(f"png.write(): image must have shape (H, W, 3), got {img.shape}")
    k = exposure(img)
    write_8bit(path, tone_map(img, k), {TEXT_KEY: f"{TONE_MAP}; in this file k = {k:.9g}",
                                        "Software": "shbake"})


def read(path, layer=None, check=None):
    """PNG previews are not lighting: the registry gives ``png`` no magic, so no file is read as
    one; this refuses a direct call."""
    raise InputError(f"{path}: a PNG preview is 8-bit sRGB, not linear lighting; bake an EXR or HDR file")

"""``sheet.png``: ground truth | SH | signed error, for a person to look at.

The two renders share one exposure (the 99th percentile of the ground truth's luminance maps to
0.9) and the sRGB transfer curve.  The error panel shows (sh - gt) / mean(gt) on a diverging map
(blue negative, white zero, red positive) over ±R, with R = max(3 × noise, 99th percentile of
|error|).  A scale bar with printed limits stands at its right; pixels outside the mask are grey.
PNG is written by Mitsuba's own Bitmap writer (no extra dependency), atomically.
"""

from __future__ import annotations

import errno

import numpy as np

from .atomic import atomic_path
from .color import luminance

# A 3×5 pixel font for the scale bar's labels.
_FONT = {
    "0": "111101101101111", "1": "010110010010111", "2": "111001111100111", "3": "111001111001111",
    "4": "101101111001001", "5": "111100111001111", "6": "111100111101111", "7": "111001001001001",
    "8": "111101111101111", "9": "111101111001111", ".": "000000000000010", "-": "000000111000000",
    "+": "000010111010000", "%": "101001010100101", " ": "000000000000000",
}
GREY = np.array([0.35, 0.35, 0.35])


def _srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def _diverging(t: np.ndarray) -> np.ndarray:
    """t in [-1, 1] → RGB in [0, 1]: blue, white, red."""
    t = np.clip(t, -1.0, 1.0)[..., None]
    blue, red, white = np.array([0.15, 0.3, 0.85]), np.array([0.85, 0.15, 0.1]), np.ones(3)
    return np.where(t < 0, white + (-t) * (blue - white), white + t * (red - white))


def _text(canvas: np.ndarray, x: int, y: int, s: str, scale: int = 2) -> None:
    for k, ch in enumerate(s):
        glyph = np.array([int(b) for b in _FONT.get(ch, _FONT[" "])], bool).reshape(5, 3)
        big = np.kron(glyph, np.ones((scale, scale), bool))
        x0 = x + k * 4 * scale
        h, w = big.shape
        region = canvas[y:y + h, x0:x0 + w]
        region[big[: region.shape[0], : region.shape[1]]] = 0.0


def render_sheet(gt: np.ndarray, sh: np.ndarray, mask: np.ndarray, noise: float) -> np.ndarray:
    """The sheet as an (H, W, 3) float array in [0, 1] (sRGB-encoded)."""
    lum = luminance(gt)
    ref = np.percentile(lum[mask], 99) if mask.any() else 1.0
    expo = 0.9 / max(ref, 1e-12)
    left, mid = _srgb(gt * expo), _srgb(sh * expo)
    mean = lum[mask].mean() if mask.any() else 1.0
    rel = (luminance(sh) - lum) / max(mean, 1e-12)
    r = max(3.0 * noise, np.percentile(np.abs(rel[mask]), 99) if mask.any() else 0.0, 1e-6)
    err = np.where(mask[..., None], _diverging(rel / r), GREY)
    h, w = lum.shape
    bar_w, label_w, gap = 14, 60, 4
    canvas = np.ones((h, 3 * w + 2 * gap + gap + bar_w + label_w, 3))
    canvas[:, :w], canvas[:, w + gap:2 * w + gap], canvas[:, 2 * w + 2 * gap:3 * w + 2 * gap] = left, mid, err
    x = 3 * w + 3 * gap
    ramp = np.linspace(1.0, -1.0, h)[:, None].repeat(bar_w, 1)
    canvas[:, x:x + bar_w] = _diverging(ramp)
    for y, label in ((0, f"+{100 * r:.1f}%"), (h // 2 - 5, "0"), (h - 10, f"-{100 * r:.1f}%")):
        _text(canvas, x + bar_w + 3, max(0, min(h - 10, y)), label)
    return canvas


def write_png(path, image: np.ndarray) -> None:
    """Write an (H, W, 3) [0, 1] image as 8-bit PNG, atomically."""
    from .backend import mitsuba

    mi = mitsuba()
    data = np.ascontiguousarray(np.round(np.clip(image, 0, 1) * 255).astype(np.uint8))
    with atomic_path(path, suffix=".png") as tmp:
        try:
            mi.Bitmap(data, mi.Bitmap.PixelFormat.RGB).write(tmp)
        except RuntimeError as e:  # Mitsuba's report of a failed write
            raise OSError(errno.EIO, " ".join(str(e).split())) from None

"""The fit's sheet (``shbake fit --sheet``, :func:`shbake.fit.write_sheet`): one row per image,
input | refit render | signed residual, for a person to look at.

* **Refit render**: the prediction F + Σ_k a_k B_k of eq. (1) of :mod:`shbake.fit`, the scene
  under the fitted lighting (:class:`shbake.fit.Refit`), exact by linearity: no render beyond
  the fit's own.
* **Exposure**: per row, the input and its refit share one tone map: the 99th percentile of the
  luminance of the input's fitted pixels maps to 0.9 (:func:`shbake.png.exposure`), negative
  values are 0, values are clipped to [0, 1] and sRGB-encoded, 8 bits (as ``compare``'s
  ``sheet.png``).
* **Residual**: input - refit in luminance, relative to the mean luminance of the input's
  fitted pixels, on the diverging map of ``compare``'s signed error panel (blue negative, white
  zero, red positive: red where the image is brighter than the refit) over ±R, R the 99th
  percentile of |residual| over the fitted pixels (at least 10⁻⁶); a scale bar with R printed
  stands at the row's right.  Where input == refit the panel is white.
* **Pixels not fitted** (outside the mask, reached by no basis render, or saturated) are grey
  (0.35, linear display value) in the refit and residual panels, and in the input panel dimmed
  halfway toward that grey.
* **Size**: small images are upscaled (nearest neighbour, an integer factor) to at least
  :data:`MIN_PANEL` pixels; an image over :data:`MAX_PANEL` pixels on a side is shown every
  k-th pixel (nearest), k the smallest integer that brings it under.  With over
  :data:`MAX_ROWS` images the sheet shows the :data:`MAX_ROWS` with the largest residual, in
  their order, and says how many it left out.

Text is Pillow's bundled scalable font; the PNG is written atomically by
:func:`shbake.png.write_8bit`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import png
from .color import luminance, srgb_encode
from .errors import UsageError
from .sheet import GREY, _diverging

MIN_PANEL = 256
MAX_PANEL = 384
MAX_ROWS = 8
TITLE_H, GAP, BAR_W, LABEL_W, LINE_H = 24, 6, 14, 70, 18
TITLES = ("input", "refit: F + sum a_k B_k", "residual: input - refit")


@dataclasses.dataclass(frozen=True)
class Row:
    """Where image ``index`` is drawn: its panels' top-left corners (y, x) in the sheet, each
    shown pixel ``scale``×``scale`` sheet pixels, every ``step``-th pixel shown; its
    ``exposure`` and residual range ``r``."""

    index: int
    corners: tuple
    scale: int
    step: int
    exposure: float
    r: float

    def at(self, panel: int, i: int, j: int) -> tuple:
        """The sheet pixel (y, x) at the centre of image pixel (i, j) (a multiple of
        ``step``) in ``panel`` (0 input, 1 refit, 2 residual)."""
        y, x = self.corners[panel]
        return (y + (i // self.step) * self.scale + self.scale // 2,
                x + (j // self.step) * self.scale + self.scale // 2)


def _shown(result) -> list:
    """The images drawn: every one, or the MAX_ROWS with the largest residual, in order."""
    n = len(result.refit)
    if n <= MAX_ROWS:
        return list(range(n))
    res = [r if math.isfinite(r) else -math.inf for r in result.residual]
    return sorted(sorted(range(n), key=lambda i: -res[i])[:MAX_ROWS])


def _size(h: int, w: int) -> tuple:
    """(step, scale) of an h × w image (module docstring)."""
    step = max(1, math.ceil(max(h, w) / MAX_PANEL))
    shown = math.ceil(w / step)
    return step, max(1, math.ceil(MIN_PANEL / shown)) if step == 1 else 1


def _residual(refit) -> tuple:
    """(relative luminance residual (H, W), its range R)."""
    lum_in, m = luminance(refit.image), refit.fitted
    mean = float(lum_in[m].mean()) if m.any() else 1.0
    rel = (lum_in - luminance(refit.render)) / max(abs(mean), 1e-12)
    r = max(float(np.percentile(np.abs(rel[m]), 99)) if m.any() else 0.0, 1e-6)
    return rel, r


def layout(result) -> tuple:
    """(the :class:`Row` of every image shown, the sheet's (height, width), the footer
    lines)."""
    if not result.refit:
        raise UsageError("write_sheet(): the result holds no refit renders (a Fit made by "
                         "shbake.fit.fit has them)")
    shown = _shown(result)
    sizes = [_size(*result.refit[i].image.shape[:2]) for i in shown]
    dims = [(math.ceil(result.refit[i].image.shape[0] / st) * sc,
             math.ceil(result.refit[i].image.shape[1] / st) * sc)
            for i, (st, sc) in zip(shown, sizes)]
    slot = max(w for _, w in dims)
    rows, y = [], TITLE_H
    for i, (st, sc), (h, _) in zip(shown, sizes, dims):
        ref = result.refit[i]
        fitted = ref.image[ref.fitted] if ref.fitted.any() else ref.image.reshape(-1, 3)
        y += LINE_H
        rows.append(Row(i, tuple((y, p * (slot + GAP)) for p in range(3)), sc, st,
                        png.exposure(fitted), _residual(ref)[1]))
        y += h + GAP
    lines = ["refit: the scene under the fitted lighting (eq. 1 of shbake.fit); residual: "
             "luminance / the input's mean,",
             "blue < 0 < red; each row's exposure maps its input's 99th-percentile luminance "
             "to 0.9 (sRGB);",
             "grey: pixels not fitted (dimmed in the input)"]
    if len(shown) < len(result.refit):
        lines.append(f"{len(result.refit) - len(shown)} more image(s) not shown: these are "
                     f"the {len(shown)} with the largest residual")
    width = 3 * (slot + GAP) + BAR_W + LABEL_W
    return rows, (y + LINE_H * len(lines) + GAP, width), lines


def _block(img: np.ndarray, step: int, scale: int) -> np.ndarray:
    return np.kron(img[::step, ::step], np.ones((scale, scale, 1)))


def render(result) -> np.ndarray:
    """The sheet of a :class:`shbake.fit.Fit` as an (H, W, 3) uint8 sRGB image."""
    from PIL import Image, ImageDraw, ImageFont

    rows, (height, width), lines = layout(result)
    canvas = np.ones((height, width, 3))
    for row in rows:
        ref = result.refit[row.index]
        m = ref.fitted[..., None]
        inp = srgb_encode(np.maximum(ref.image, 0) * row.exposure)
        fit = srgb_encode(np.maximum(ref.render, 0) * row.exposure)
        rel, _ = _residual(ref)
        panels = (np.where(m, inp, 0.5 * (inp + GREY)), np.where(m, fit, GREY),
                  np.where(m, _diverging(rel / row.r), GREY))
        for (y, x), img in zip(row.corners, panels):
            block = _block(img, row.step, row.scale)
            canvas[y:y + block.shape[0], x:x + block.shape[1]] = block
        h = block.shape[0]
        bar_x = row.corners[2][1] + block.shape[1] + GAP
        ramp = np.linspace(1.0, -1.0, h)[:, None].repeat(BAR_W, 1)
        canvas[y:y + h, bar_x:bar_x + BAR_W] = _diverging(ramp)

    im = Image.fromarray(np.round(np.clip(canvas, 0, 1) * 255).astype(np.uint8))
    draw = ImageDraw.Draw(im)
    font, small = ImageFont.load_default(size=15), ImageFont.load_default(size=12)
    for p, title in enumerate(TITLES):
        draw.text((rows[0].corners[p][1] + 3, 4), title, fill=(0, 0, 0), font=font)
    for row in rows:
        ref = result.refit[row.index]
        res = result.residual[row.index] if row.index < len(result.residual) else float("nan")
        y, _ = row.corners[0]
        draw.text((3, y - LINE_H + 2), f"{row.index}: {ref.name} (residual {res:.3g}, "
                  f"{int(ref.fitted.sum())} pixels fitted)", fill=(0, 0, 0), font=small)
        h = math.ceil(ref.image.shape[0] / row.step) * row.scale
        bar_x = (row.corners[2][1] + math.ceil(ref.image.shape[1] / row.step) * row.scale
                 + GAP + BAR_W + 3)
        for ty, label in ((y, f"+{100 * row.r:.2g}%"), (y + h // 2 - 6, "0"),
                          (y + h - 14, f"-{100 * row.r:.2g}%")):
            draw.text((bar_x, ty), label, fill=(0, 0, 0), font=small)
    for i, line in enumerate(lines):
        draw.text((3, height - GAP - LINE_H * (len(lines) - i)), line, fill=(0, 0, 0), font=small)
    return np.asarray(im)


def write(result, path) -> None:
    """Write :func:`render` as a PNG, atomically (:func:`shbake.png.write_8bit`)."""
    png.write_8bit(path, render(result), text={"shbake": "fit sheet: input | refit | "
                                                         "residual (shbake.fitsheet)"})

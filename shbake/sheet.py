"""``sheet.png``: ground truth | SH | SH + lights | signed error, for a person to look at.

* Panels are titled, and small renders are upscaled (nearest neighbour, an integer factor) to at
  least ``MIN_PANEL`` pixels, so a 96 px render is still readable.
* The renders share one exposure (the 99th percentile of the ground truth's luminance maps to
  0.9) and the sRGB transfer curve.
* The error panel shows (model - gt) / mean(gt) of the best model (SH + lights where there are
  lights) on a diverging map (blue negative, white zero, red positive) over ±R, with
  R = max(3 × noise, 99th percentile of |error|); a scale bar with printed limits stands at its
  right, and pixels outside the mask are grey.
* Below the panels: the metrics (relative RMSE of each model, the noise, what is predicted
  without rendering) and each light; each light's direction is marked (a numbered ring) on the
  pixel whose normal faces it most, where one faces it within 10°.

Text is drawn with Pillow's bundled scalable font; the PNG is written by :func:`shbake.png.write_8bit`.
"""

from __future__ import annotations

import math

import numpy as np

from .color import luminance, srgb_encode as _srgb
from . import png
from .png import write_8bit as write_png  # noqa: F401  (compare writes sheet.png with it)

GREY = np.array([0.35, 0.35, 0.35])
#: Panels are upscaled (nearest) to at least this many pixels wide.
MIN_PANEL = 256
TITLE_H, GAP, BAR_W, LABEL_W, LINE_H = 24, 6, 14, 70, 18
MARK = (0.0, 0.85, 0.95)


def _diverging(t: np.ndarray) -> np.ndarray:
    """t in [-1, 1] → RGB in [0, 1]: blue, white, red."""
    t = np.clip(t, -1.0, 1.0)[..., None]
    blue, red, white = np.array([0.15, 0.3, 0.85]), np.array([0.85, 0.15, 0.1]), np.ones(3)
    return np.where(t < 0, white + (-t) * (blue - white), white + t * (red - white))


def _pct(x) -> str:
    return "n/a" if x is None else f"{100 * x:.3g}%"


def metric_lines(m: dict) -> list:
    """The lines printed under the panels (also what a test reads back)."""
    lines = [f"l_max {m['l_max']}, {m['spp']} spp x {m['passes']} passes, {m['size']} px, "
             f"{m['pixels']} pixels compared; noise of the ground truth {_pct(m['noise_rel_rmse'])}",
             f"SH: rel. RMSE {_pct(m['rel_rmse'])} (beyond noise {_pct(m['excess_rel_rmse'])}), "
             f"predicted {_pct(m['predicted_truncation_rel_rmse'])} on these pixels, "
             f"{_pct(m['predicted_truncation_rel_rmse_sphere'])} over the sphere"]
    lit = m.get("lights")
    if lit:
        lines.append(f"SH + {lit['count']} light{'s' if lit['count'] != 1 else ''}: rel. RMSE "
                     f"{_pct(lit['rel_rmse'])} (beyond noise {_pct(lit['excess_rel_rmse'])}), "
                     f"predicted {_pct(lit['predicted_rel_rmse_sphere'])} over the sphere; "
                     f"min E {min(lit['min_irradiance']):.4g}")
        for k, light in enumerate(lit["lights"]):
            d = light["direction"]
            lines.append(f"  light {k + 1}: direction ({d[0]:.3f}, {d[1]:.3f}, {d[2]:.3f}), "
                         f"E_perp {', '.join(f'{v:.4g}' for v in light['irradiance'])}, "
                         f"{light['solid_angle']:.3g} sr")
    return lines


def panel_titles(m: dict, lights: bool) -> list:
    """The panels' titles, left to right (also what a test reads back)."""
    return (["ground truth (Mitsuba)", f"SH, l_max {m['l_max']}"]
            + ([f"SH + lights ({m['lights']['count']})"] if lights else [])
            + [f"signed error, {'SH + lights' if lights else 'SH'}"])


def render_sheet(report) -> np.ndarray:
    """The sheet of a :class:`shbake.compare.Report` as an (H, W, 3) uint8 sRGB image."""
    from PIL import Image, ImageDraw, ImageFont

    gt, mask, m = report.groundtruth, report.mask, report.metrics
    lum = luminance(gt)
    expo = png.exposure(gt[mask]) if mask.any() else png.WHITE  # the previews' one tone map
    best = report.sh if report.sh_lights is None else report.sh_lights
    mean = lum[mask].mean() if mask.any() else 1.0
    rel = (luminance(best) - lum) / max(mean, 1e-12)
    r = max(3.0 * m["noise_rel_rmse"], np.percentile(np.abs(rel[mask]), 99) if mask.any() else 0.0, 1e-6)
    images = [_srgb(gt * expo), _srgb(report.sh * expo)] + (
        [] if report.sh_lights is None else [_srgb(report.sh_lights * expo)]) + [
        np.where(mask[..., None], _diverging(rel / r), GREY)]
    panels = list(zip(panel_titles(m, report.sh_lights is not None), images))

    h0, w0 = lum.shape
    k = max(1, math.ceil(MIN_PANEL / w0))
    h, w = h0 * k, w0 * k
    lines = metric_lines(m)
    width = len(panels) * (w + GAP) + BAR_W + LABEL_W
    height = TITLE_H + h + GAP + LINE_H * len(lines) + GAP
    canvas = np.ones((height, width, 3))
    for p, (_, img) in enumerate(panels):
        x = p * (w + GAP)
        canvas[TITLE_H:TITLE_H + h, x:x + w] = np.kron(img, np.ones((k, k, 1)))
    bar_x = len(panels) * (w + GAP)
    ramp = np.linspace(1.0, -1.0, h)[:, None].repeat(BAR_W, 1)
    canvas[TITLE_H:TITLE_H + h, bar_x:bar_x + BAR_W] = _diverging(ramp)

    im = Image.fromarray(np.round(np.clip(canvas, 0, 1) * 255).astype(np.uint8))
    draw = ImageDraw.Draw(im)
    font, small = ImageFont.load_default(size=15), ImageFont.load_default(size=12)
    for p, (title, _) in enumerate(panels):
        draw.text((p * (w + GAP) + 3, 4), title, fill=(0, 0, 0), font=font)
    for y, label in ((TITLE_H, f"+{100 * r:.2g}%"), (TITLE_H + h // 2 - 6, "0"),
                     (TITLE_H + h - 14, f"-{100 * r:.2g}%")):
        draw.text((bar_x + BAR_W + 3, y), label, fill=(0, 0, 0), font=small)
    for i, line in enumerate(lines):
        draw.text((3, TITLE_H + h + GAP + i * LINE_H), line, fill=(0, 0, 0), font=small)
    colour = tuple(int(255 * c) for c in MARK)
    marked = [p for p, (title, _) in enumerate(panels) if not title.startswith("signed")]
    for n, at in enumerate(report.light_pixels):
        if at is None:
            continue
        cy, cx = TITLE_H + at[0] * k + k // 2, at[1] * k + k // 2
        rad = max(5, 2 * k)
        for p in marked:
            x = p * (w + GAP) + cx
            draw.ellipse((x - rad, cy - rad, x + rad, cy + rad), outline=colour, width=2)
            draw.text((x + rad + 1, cy - rad - 12), str(n + 1), fill=colour, font=small)
    return np.asarray(im)


"""Every line the command line prints besides errors: tables, reports and messages.

The commands in :mod:`shbake.cli` parse, call the library and print what these functions
return; none of them writes a file.  The coefficient files themselves are
:mod:`shbake.jsonio`'s.
"""

from __future__ import annotations

import os

import numpy as np

from .. import conventions as cv
from ..diagnostics import minimum
from ..jsonio import strict_dumps
from ..irradiance import a_hat_per_index
from ..ldr import sentence
from ..probes.capture import ON_GEOMETRY_FRACTION
from ..probes.validity import describe, interpolation_error
from ..result import SH


def table(sh: SH, quantity: str = cv.IRRADIANCE) -> str:
    """A readable table of one quantity's coefficients."""
    coeffs = sh.irradiance if quantity == cv.IRRADIANCE else sh.radiance
    lines = [f"{sh.source.label}: {_conventions(sh)}",
             f"{quantity} coefficients" + (" E_lm = A_l L_lm (E(n) = sum E_lm Y_lm(n))"
                                            if quantity == cv.IRRADIANCE else " L_lm"),
             f"{'k':>4} {'l':>3} {'m':>4} {'R':>14} {'G':>14} {'B':>14}"]
    for k, row in enumerate(coeffs):
        l, m = cv.sh_lm(k)
        lines.append(f"{k:>4} {l:>3} {m:>4} " + " ".join(f"{v:>14.6g}" for v in row))
    return "\n".join(lines) + "\n"


def _conventions(sh: SH) -> str:
    """``l_max 2, 9 coefficients, frame ..., basis ..., order k = ...``: the table's and info's
    first line after the name (which may hold anything, even a newline: it is the file's)."""
    return (f"l_max {sh.l_max}, {cv.n_coeffs(sh.l_max)} coefficients, frame {sh.frame}, "
            f"basis {sh.basis}, order k = {sh.order}")


def bake_message(sh: SH, output: str | None) -> str:
    """The stderr line after a bake: what was written (or which layout auto chose)."""
    src = sh.source
    by = " from the envmap attribute" if src.layout_by == "envmap attribute" else ""
    chose = f", layout {src.layout} (auto{by})" if src.layout_chosen == "auto" else ""
    if output:
        n = len(sh.lights)
        lights = f", {_lights_phrase(n)}" if sh.lights or (
            sh.diagnostics and sh.diagnostics.lights is not None) else ""
        n_c = cv.n_coeffs(sh.l_max)
        return (f"shbake: wrote {output} (l_max {sh.l_max}, {n_c} RGB "
                f"coefficient{'s' * (n_c != 1)}{lights}{chose})")
    return f"shbake: {chose[2:]}" if chose else ""


def info_text(sh: SH, where: str) -> str:
    """``shbake info``: conventions and diagnostics of a coefficient file."""
    d = sh.diagnostics.to_dict() if sh.diagnostics is not None else None
    if d is None:  # e.g. written by another tool: what the coefficients alone can tell
        mins, dirs, neg = minimum(sh.radiance * a_hat_per_index(sh.l_max)[:, None])
        d = {"min_irradiance": mins, "min_direction": dirs, "negative_fraction": neg,
             "truncation_rel_rmse": None, "window": {"type": "unknown"}}
    w = d.get("window") or {}
    src = sh.source
    lines = [f"{where}: {_conventions(sh)}",
             f"  source: {src.label}"
             + (f" (layout {src.layout})" if src.layout else "")
             + (f", baked on {src.variant}" if src.variant else ""),
             "  units: radiance = the map's; irradiance E(n) = integral L max(0, n.w) dw; diffuse: albedo*E/pi",
             "  min E (R, G, B): " + ", ".join(f"{v:.6g}" for v in d["min_irradiance"])
             + f" at direction {tuple(round(x, 4) for x in d['min_direction'][1])} (G)",
             "  sphere fraction with E < 0 (R, G, B): " + ", ".join(f"{100 * v:.2f}%" for v in d["negative_fraction"]),
             ("  predicted error of E, SH + lights" if sh.lights else "  truncation error of E")
             + " (RMS over the sphere / mean E): " + (
                 f"{100 * d['truncation_rel_rmse']:.3g}% (bands {sh.l_max + 1}..{d.get('l_high')})"
                 + (f"; Monte-Carlo noise taken out: {100 * d['truncation_noise_rel_rmse']:.3g}%"
                    if d.get("truncation_noise_rel_rmse") is not None else "")
                 if d.get("truncation_rel_rmse") is not None else
                 d.get("truncation_rel_rmse_reason", "unknown (no higher bands recorded)")),
             f"  window: {w.get('type', 'none')}" + (
                 f" ({w.get('spec', w.get('type'))}, weights "
                 f"{', '.join(f'{x:.4g}' for x in w['weights'])}; "
                 + (f"costs {100 * w['cost_rel_rmse']:.3g}% RMS of E)"
                    if w.get("cost_rel_rmse") is not None else
                    f"cost: {w.get('cost_rel_rmse_reason', 'not recorded')})")
                 if "weights" in w else "")]
    if src.negative_pixels:  # kept, with or without a warning (shbake.baking.negative_policy)
        lines.insert(3, f"  negative pixel values: {src.negative_pixels} kept" + (
            f" ({100 * src.negative_energy:.2g}% of the map's energy)"
            if src.negative_energy is not None else ""))
    if src.dynamic_range is not None:  # an 8- or 16-bit sRGB map: under its source line
        lines.insert(2, f"  {sentence(src.dynamic_range)}")
    lines += lights_lines(sh, d)
    if sh.std_error is not None:
        lines.append(f"  std_error: max {sh.std_error.max():.3g} (|L00| {abs(sh.radiance[0]).max():.4g})")
    return "\n".join(lines) + "\n"


def _lights_phrase(n: int) -> str:
    return f"{n} directional light{'s' if n != 1 else ''}"


def lights_lines(sh: SH, diag: dict | None) -> list:
    """``shbake info``'s lines about the directional lights and the figures without them."""
    out = []
    asked = (diag or {}).get("lights") or {}
    if sh.lights or asked:
        out.append(f"  lights: {len(sh.lights)} directional"
                   + (f" (asked for {asked.get('requested')}; {asked.get('rule')})" if asked else "")
                   + "; E(n) = SH + sum E_perp max(0, n.s)")
    for k, light in enumerate(sh.lights):
        d = light.to_dict()
        out.append(f"    light {k}: direction ({', '.join(f'{v:.4f}' for v in d['direction'])}), "
                   f"E_perp (R, G, B) {', '.join(f'{v:.6g}' for v in d['irradiance'])}, "
                   f"{d['solid_angle']:.4g} sr, {d['texels']} texels, cap {d['radius_deg']:.3g} deg")
    plain = (diag or {}).get("without_lights")
    if plain:
        t = plain.get("truncation_rel_rmse")
        out.append("    without the lights: min E (R, G, B) "
                   + ", ".join(f"{v:.6g}" for v in plain["min_irradiance"])
                   + (f"; truncation error of E {100 * t:.3g}%" if t is not None else ""))
    return out


COMPARE_KEYS = ("rel_rmse", "noise_rel_rmse", "excess_rel_rmse", "predicted_truncation_rel_rmse",
                "predicted_truncation_rel_rmse_sphere", "max_rel_err", "pixels")


def compare_summary(metrics: dict) -> str:
    """The metrics ``shbake compare`` prints on stdout (JSON)."""
    out = {k: metrics[k] for k in COMPARE_KEYS}
    if "lights" in metrics:
        out["lights"] = {k: v for k, v in metrics["lights"].items() if k != "lights"}
    return strict_dumps(out, indent=1) + "\n"


def compare_written(folder: str, files) -> str:
    """After ``shbake compare``: the folder and its files (:meth:`shbake.compare.Report.files`)."""
    return f"shbake: wrote {folder.rstrip('/')}/ ({', '.join(files)})"


def compare_failure(metrics: dict, tol: float) -> str | None:
    """The FAIL line when the error beyond noise exceeds ``tol`` (None: it passes): of SH +
    lights where the comparison has lights, else of SH."""
    m, what = (metrics["lights"], "SH + lights") if "lights" in metrics else (metrics, "SH")
    if m["excess_rel_rmse"] <= tol:
        return None
    return (f"shbake compare: FAIL: {what} error beyond noise {m['excess_rel_rmse']:.4g} > --tol "
            f"{tol:g} (rel_rmse {m['rel_rmse']:.4g}, noise {metrics['noise_rel_rmse']:.4g})")


def diff_line(result) -> str:
    """``shbake diff``'s verdict (an :class:`shbake.imagediff.Diff`)."""
    r, c = result, result.noise
    verdict = 'pass' if r.passed else 'FAIL'
    if c is None:
        return f"{r.metric} {r.value:.6g} ({'<=' if r.metric != 'psnr' else '>='} {r.tol:g}): {verdict}"
    return (f"{r.metric} {r.value:.6g}, noise {c.noise:.4g} (image {c.image_noise:.4g}, reference "
            f"{c.reference_noise:.4g}): beyond noise {c.excess:.4g} "
            f"({'<=' if c.excess <= c.excess_limit else '>'} {c.excess_limit:.4g}), mean shift "
            f"{c.shift:+.4g} ({'within' if abs(c.shift) <= c.shift_limit else 'beyond'} "
            f"±{c.shift_limit:.4g}; --tol {r.tol:g}): {verdict}")


def probe_messages(probe, output: str | None) -> list:
    """(stderr lines) after ``shbake probe``: what was written (bake_probe warns about a probe
    inside or on geometry, :class:`shbake.probes.probe.ProbeGeometryWarning`)."""
    out = []
    if output:
        l00 = float(abs(probe.sh.radiance[0]).max())
        rel = f"max std_error / |L00| = {probe.std_error.max() / l00:.2g}" if l00 > 0 else \
            "no light reaches this point (L00 = 0)"
        out.append(f"shbake: wrote {output} (l_max {probe.sh.l_max}, {rel})")
    return out


#: The unconstrained directions ``fit_lines`` prints, weakest first (the file holds them all).
UNCONSTRAINED_SHOWN = 6


def fit_lines(result, output: str) -> list:
    """(stdout lines) after ``shbake fit``: what was written, each image's residual, and the
    directions of the coefficients the images do not constrain."""
    l00 = float(abs(result.sh.radiance[0]).max())
    rel = (f"max std_error / |L00| = {result.sh.std_error.max() / l00:.2g}" if l00 > 0 else
           "L00 = 0")
    out = [f"shbake: wrote {output} (l_max {result.sh.l_max}, {rel})"]
    sat = result.saturated or (0,) * len(result.images)
    for name, r, n, k in zip(result.images, result.residual, result.pixels, sat):
        clip = f"; {k} saturated pixels left out" if k else ""
        out.append(f"  {name}: residual {r:.3g} (relative RMS over {n} pixels{clip})")
    dirs = result.light_direction_std_deg or (None,) * len(result.sh.lights)
    for light, se, sd in zip(result.sh.lights, result.light_std_error, dirs):
        d = ", ".join(f"{v:.4f}" for v in light.direction)
        e = ", ".join(f"{v:.4g}" for v in light.irradiance)
        s = ", ".join(f"{v:.2g}" for v in se)
        where = f" +- {sd:.2g} deg" if sd is not None else ""
        out.append(f"  light: direction ({d}){where}, E_perp ({e}) +- ({s})")
    scale = getattr(result, "scale", None)
    if scale is not None and scale.value is not None:
        out.append(f"  albedo scale: {scale.value:.4f} +- {scale.std_error:.2g} (fitted)")
    elif scale is not None:
        out.append(f"  albedo scale: not constrained by these images ({scale.reason}): the "
                   f"coefficients are for the albedo as given, times 1/s")
    shown = sorted(result.unconstrained, key=lambda u: u.relative_singular_value)
    for u in shown[:UNCONSTRAINED_SHOWN]:
        names = ", ".join(f"L{l},{m}" for l, m in u.coefficients) or "spread over many"
        out.append(f"  unconstrained: singular value {u.relative_singular_value:.3g} of the "
                   f"largest (below {result.rcond:g}), mostly {names}")
    if len(shown) > UNCONSTRAINED_SHOWN:
        out.append(f"  ... and {len(shown) - UNCONSTRAINED_SHOWN} more unconstrained "
                   f"directions (all {len(shown)} in the file's fit.unconstrained; a diffuse "
                   f"object never sees the odd bands above 1)")
    if any(result.noise_limited):
        out.append(f"  not solved: {max(result.noise_limited)} direction(s) whose signal the "
                   f"basis renders' noise hides (0 there, with a standard error as large as "
                   f"what that leaves out); more --spp solves them")
    if result.regularize:
        out.append(f"  regularized toward {result.prior} (lambda {result.regularize:g})")
    elif result.unconstrained:
        out.append("  (their coefficients are the images' noise; more views, or --regularize, "
                   "pull them toward a prior)")
    return out


def _grid_figures(grid) -> np.ndarray:
    """The grid's truncation figures with NaN where a probe is inside geometry or unlit."""
    return np.where(grid.inside, np.nan, grid.truncation)


def _grid_truncation(grid) -> str:
    """The worst and median probe truncation of a grid (probes outside geometry), or why not."""
    if grid.truncation is None:
        return "truncation error of E: not recorded (a grid saved before shbake recorded it)"
    t = _grid_figures(grid)
    t = t[np.isfinite(t)]
    if not t.size:
        return "truncation error of E: undefined (no lit probe outside geometry)"
    return (f"truncation error of E (RMS over the sphere / mean E, bands {grid.l_max + 1}.."
            f"{grid.meta.get('l_high')}): median {100 * np.median(t):.3g}%, worst {100 * t.max():.3g}%")


def _replaced(grid) -> str:
    """How many probes dilation replaced, or that the grid is as traced."""
    if grid.replaced is None:
        return "not dilated (probes on geometry as traced)"
    return f"{int(grid.replaced.sum())} on geometry replaced from their neighbours (dilation)"


def grid_message(grid, output: str) -> str:
    return (f"shbake: wrote {output} ({grid.res[0]}x{grid.res[1]}x{grid.res[2]} probes, "
            f"{int(grid.inside.sum())} inside geometry, {_replaced(grid)}, l_max {grid.l_max}; "
            f"{_grid_truncation(grid)})")


def volume_message(to: str, grid, output: str) -> str:
    """After a probe volume is written (``grid --to``, ``export grid.npz --to``): the probes,
    the box of one cell per probe (centre and size: three's box, Bevy's Transform), the
    replaced probes and the interpolation error."""
    from ..volumes.core import cell_box  # here: a plain bake imports no export targets

    box = cell_box(grid.positions())
    where = "" if box is None else (
        f", one cell per probe: centre {tuple(round(float(v), 6) for v in (box[0] + box[1]) / 2)}"
        f", size {tuple(round(float(v), 6) for v in box[1] - box[0])}")
    return (f"shbake: wrote {output} ({to} probe volume, {grid.res[0]}x{grid.res[1]}x"
            f"{grid.res[2]} probes{where}, {_replaced(grid)}; "
            f"{describe(interpolation_error(grid))})")


def grid_info_text(grid, where: str) -> str:
    """``shbake info`` of a probe grid (.npz): its layout, capture and truncation figures."""
    lo, hi = grid.bbox[:3], grid.bbox[3:]
    lines = [f"{where}: probe grid {grid.res[0]}x{grid.res[1]}x{grid.res[2]}, l_max {grid.l_max}, "
             f"frame {cv.FRAME}, basis {cv.BASIS}, order {cv.ORDER}",
             f"  box: {tuple(lo)} .. {tuple(hi)}; scene {grid.meta.get('scene', '?')}, "
             f"{grid.meta.get('spp', '?')} spp, capture {grid.meta.get('capture', '?')}, "
             f"{grid.meta.get('batches', '?')} batches",
             f"  probes inside geometry: {int(grid.inside.sum())}"
             + ("" if grid.on_geometry is None else
                f"; seeing back faces in more than {100 * ON_GEOMETRY_FRACTION:.0f}% of "
                f"directions (inside or on geometry): {int(grid.on_geometry.sum())}"),
             f"  {_replaced(grid)}",
             f"  {_grid_truncation(grid)}",
             f"  {describe(interpolation_error(grid))}"]
    if grid.truncation is not None and np.isfinite(_grid_figures(grid)).any():
        k = np.unravel_index(np.nanargmax(_grid_figures(grid)), grid.res)
        lines.append(f"  worst probe: index {tuple(int(v) for v in k)} at "
                     f"{tuple(round(float(v), 4) for v in grid.positions()[k])}; noise taken out "
                     f"{100 * grid.truncation_noise[k]:.3g}%")
    return "\n".join(lines) + "\n"


def convert_message(info: dict, output: str) -> str:
    return (f"shbake: wrote {output} ({info['from']} -> {info['to']}, size {info['size']}, "
            f"{info['pixel_type']})")


def export_message(to: str, placement: str, output: str, lights: int = 0) -> str:
    """After ``shbake export``: the target, the frame the file is in (:func:`export.placement`)
    and the directional lights it carries."""
    with_lights = f", with {_lights_phrase(lights)}" if lights else ""
    return f"shbake: wrote {output} ({to}: {placement}{with_lights})"


def rotate_message(sh: SH, output: str) -> str:
    return f"shbake: wrote {output} (l_max {sh.l_max}, rotated)"


#: Marks a batch row whose E(n) goes below 0 somewhere (shbake.baking.NegativeIrradianceWarning).
NEGATIVE_MARK = "*"


def batch_header(lit: bool) -> str:
    """The batch table's header line (``lit``: with a lights column)."""
    return (f"{'file':<40} {'status':<7} {'layout':<8} {'l_max':>5} {'min E (G)':>12} {'trunc.':>8} "
            + (f"{'lights':>6} " if lit else "") + f"{'time':>7}")


def batch_row(r, lit: bool) -> str:
    """One map's line of the batch table (as it finishes, and in the table at the end); min E
    is marked :data:`NEGATIVE_MARK` where E < 0 somewhere."""
    name = r.path if len(r.path) <= 40 else "…" + r.path[-39:]
    if not r.ok:
        return f"{name:<40} {'FAILED':<7} {r.error}"
    e = (f"{r.min_irradiance[1]:.4g}" if len(r.min_irradiance) > 1 else "-") + (
        NEGATIVE_MARK if r.negative_e else "")
    t = f"{100 * r.truncation_rel_rmse:.2f}%" if r.truncation_rel_rmse is not None else "-"
    status = "skipped" if r.skipped else "ok"
    return (f"{name:<40} {status:<7} {r.layout:<8} {r.l_max:>5} {e:>12} {t:>8} "
            + (f"{r.lights:>6} " if lit else "") + f"{r.seconds:>6.2f}s")


def batch_summary(results) -> str:
    """The table printed after a batch (input order); skipped maps are marked ``skipped``."""
    lit = any(r.ok and r.lights for r in results)  # a lights column where a map has lights
    rows = [batch_header(lit)] + [batch_row(r, lit) for r in results]
    if any(r.ok and r.negative_e for r in results):
        rows.append(f"{NEGATIVE_MARK} E < 0 on part of the sphere: bake it with --sun or --window auto")
    ok, skipped = sum(r.ok for r in results), sum(r.skipped for r in results)
    rows.append(f"{len(results)} maps: {ok - skipped} baked, "
                + (f"{skipped} skipped, " if skipped else "") + f"{len(results) - ok} failed")
    return "\n".join(rows) + "\n"


def skipped_message(results) -> str:
    """The stderr line after a batch that skipped unchanged outputs (empty: none skipped)."""
    n = sum(r.skipped for r in results)
    return (f"shbake: skipped {n} unchanged map{'s' if n != 1 else ''} of {len(results)} "
            f"(outputs left as they were)") if n else ""


def ibl_written(engine: str, paths) -> str:
    """``shbake ibl``'s line for one engine's folder of files."""
    folder = os.path.dirname(paths[0])
    names = ", ".join(os.path.basename(p) for p in paths)
    return f"shbake: wrote {folder}{os.sep} ({engine}): {names}"

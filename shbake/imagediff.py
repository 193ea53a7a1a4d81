"""Image regression metrics for pipelines: compare two HDR images, optionally under a mask.

All metrics are on luminance (Rec.709 Y) of the masked pixels:

* ``rel-rmse``: sqrt(mean((a - b)²)) / mean(b)   (b is the reference); pass if <= tol.
* ``psnr``: 10 log10(max(b)² / mean((a - b)²)) in dB; pass if >= tol.
* ``max-rel``: max |a - b| / max(|b|, 1e-3·mean|b|); pass if <= tol.

Identical images always pass (every metric at its best value).  A reference whose mean (for
rel-rmse) or peak (for psnr) luminance is not positive has no scale to be relative to: the
metric refuses it with a message, instead of dividing by it.

The regression check is :func:`diff_files`: the tolerance rule (:func:`check_tol`: each
metric's default, never a negative one for an error metric), the metric of two files and the
verdict, as a :class:`Diff`.

Noise (rel-rmse only)
---------------------
A render's **noise** ``n`` is the relative RMS of its Monte-Carlo noise on luminance:
``n = sqrt(mean_i Var[Y_i]) / mean_i Y_i`` over the compared pixels ``i``, where ``Var[Y_i]``
is the variance of pixel ``i``'s luminance between independent renders of the same recipe
(other seeds).  :func:`noise_from_passes` measures it from independent passes; ``shbake
compare`` measures it the same way (``noise_rel_rmse``).  An EXR records its own noise in the
header attribute :data:`NOISE_KEY` (``shbake_noise_rel_rmse``, a string holding the number):
``shbake compare`` writes it into ``groundtruth.exr`` (and 0 into ``sh.exr``: computed, not
sampled), :mod:`shbake.testing` into its references.

Two independent images of noise ``n_a`` and ``n_b`` differ by ``n² = n_a² + n_b²`` in mean
squared relative error from noise alone.  With a noise the rel-rmse check (:func:`noise_check`)
judges the error *beyond* it, and passes when both

1. the excess ``sqrt(max(0, err² - n²))`` is at most ``sqrt(tol² + SIGMAS · s)``: the RMS
   error beyond noise is within ``tol`` once the sampling spread of the N pixels' own noise
   is allowed for.  ``s`` is the standard error of ``err²`` under noise alone: measured from
   the pixels' squared differences (``std(d²) / sqrt(N)``, relative), which follows noise
   that is uneven across the image, but at most ``n² sqrt(2 NOISE_SPREAD / N)``, what
   Gaussian noise of at most that unevenness (``mean σ⁴ / (mean σ²)²`` = :data:`NOISE_SPREAD`
   = 8; 2.2-5.6 measured on shbake's sphere and ellipsoid, 32², 64-256 spp) can give, so
   that a change confined to a few pixels, whose squared differences spread widely, is not
   mistaken for spread noise; and
2. the mean shift ``mean(d) / mean(b)`` is within ``tol + SIGMAS · n / sqrt(N)``: a global
   change (a few % brighter), which the RMS of a noisy image hides, fails once it is ``tol``
   beyond ``SIGMAS`` standard errors of the mean difference.

It assumes the pixels' noise is independent between pixels (a box pixel filter, as shbake's
scenes use; not a denoised or Gaussian-filtered image) and that the noise figures are
measured over the same pixels as the check compares (``compare`` measures over its
``mask.exr``).  With ``SIGMAS`` = 4, noise alone fails a check about once in 10⁴ (each part is
a 4-standard-error bound), and the smallest global change that always fails is about
``tol + 4 n / sqrt(N)`` (:attr:`NoiseCheck.shift_limit`, printed by ``shbake diff``).  A
noise of 0 is the plain rule (``err <= tol``; the shift is never more than ``err``).  psnr and
max-rel have no such rule (a peak and a maximum of noise do not subtract), so a noise is
refused for them and a recorded one is not used.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os

import numpy as np

from .atomic import check_distinct, check_writable
from .color import luminance
from .errors import InputError, UsageError
from .images import format_for_output, read_image, write_image

METRICS = ("rel-rmse", "psnr", "max-rel")
DEFAULT_TOL = {"rel-rmse": 0.01, "psnr": 40.0, "max-rel": 0.05}

#: The EXR header attribute that records an image's own noise (module docstring).
NOISE_KEY = "shbake_noise_rel_rmse"
#: Standard errors allowed for the sampling spread of noise (module docstring).
SIGMAS = 4.0
#: The most uneven noise the rel-rmse check allows for: mean(σ⁴) / mean(σ²)² over the pixels
#: (1 for even noise; 2.2-5.6 measured on shbake's scenes, module docstring).
NOISE_SPREAD = 8.0


def _luminances(a: np.ndarray, b: np.ndarray, mask=None) -> tuple:
    """The luminance of the masked pixels of ``a`` and of reference ``b`` (float64)."""
    if a.shape[:2] != b.shape[:2]:
        raise InputError(f"images differ in size: {a.shape[1]}x{a.shape[0]} vs "
                         f"{b.shape[1]}x{b.shape[0]}")
    m = np.ones(a.shape[:2], bool) if mask is None else np.asarray(mask, bool)
    if not m.any():
        raise InputError("the mask selects no pixel")
    return luminance(a)[m], luminance(b)[m]


def metric(a: np.ndarray, b: np.ndarray, name: str = "rel-rmse", mask=None) -> float:
    """The metric ``name`` of image ``a`` against reference ``b`` (module docstring)."""
    if name not in METRICS:
        raise UsageError(f"metric(): name must be one of {', '.join(METRICS)}, got {name!r}")
    la, lb = _luminances(a, b, mask)
    mse = float(np.mean((la - lb) ** 2))
    if mse == 0:  # identical images always pass, whatever the reference holds
        return math.inf if name == "psnr" else 0.0
    if name == "rel-rmse":
        mean = float(np.mean(lb))
        if not mean > 0:
            raise InputError(f"the reference's mean luminance is {mean:.6g}, not positive: a "
                             f"relative RMSE is undefined (use metric='psnr' or 'max-rel')")
        return math.sqrt(mse) / mean
    if name == "psnr":
        peak = float(lb.max())
        if not peak > 0:
            raise InputError(f"the reference's peak luminance is {peak:.6g}, not positive: PSNR "
                             f"is undefined (use metric='max-rel')")
        return 10.0 * math.log10(peak ** 2 / mse)
    scale = float(np.mean(np.abs(lb)))
    floor = 1e-3 * scale if scale > 0 else 1e-12
    return float(np.max(np.abs(la - lb) / np.maximum(np.abs(lb), floor)))


_metric = metric  # for diff_files, whose parameter of that name hides the function


def passes(value: float, name: str, tol: float) -> bool:
    """Whether ``value`` of metric ``name`` passes ``tol``: psnr at or above, the errors at or
    below."""
    return value >= tol if name == "psnr" else value <= tol


def check_tol(metric: str = "rel-rmse", tol: float | None = None) -> float:
    """The tolerance a check of ``metric`` uses: ``tol``, or the metric's :data:`DEFAULT_TOL`.

    Raises
    ------
    UsageError
        An unknown metric, a tolerance that is not a finite number, or a negative one for an
        error metric (rel-rmse and max-rel are never negative; psnr in dB may be).
    """
    if metric not in METRICS:
        raise UsageError(f"metric must be one of {', '.join(METRICS)}, got {metric!r}")
    if tol is None:
        return DEFAULT_TOL[metric]
    if isinstance(tol, bool) or not isinstance(tol, numbers.Real) or not math.isfinite(tol):
        raise UsageError(f"tol must be a finite number, got {tol!r}")
    if metric != "psnr" and tol < 0:
        raise UsageError(f"tol= for metric={metric} must be >= 0 (an error never is negative), "
                         f"got {tol:g}")
    return float(tol)


def check_noise(noise, name: str = "noise") -> float:
    """A noise figure (module docstring): a finite number >= 0, else UsageError naming
    ``name``."""
    if isinstance(noise, bool) or not isinstance(noise, numbers.Real) or \
            not (math.isfinite(noise) and noise >= 0):
        raise UsageError(f"{name}= must be a finite number >= 0 (a relative RMS noise), "
                         f"got {noise!r}")
    return float(noise)


def noise_attributes(noise: float) -> dict:
    """The EXR header attributes that record ``noise`` (:data:`NOISE_KEY`, exactly)."""
    return {NOISE_KEY: repr(check_noise(noise))}


def recorded_noise(image) -> float | None:
    """The noise an image file records (:data:`NOISE_KEY`), or None: from an
    :class:`shbake.images.Image` (its header's attributes)."""
    value = image.header.attributes.get(NOISE_KEY)
    if value is None:
        return None
    try:
        return check_noise(float(value.decode() if isinstance(value, bytes) else value))
    except (TypeError, ValueError, UsageError):
        raise InputError(f"{image.header.path}: the {NOISE_KEY} attribute is {value!r}, not a "
                         f"noise figure (a finite number >= 0)") from None


def noise_from_passes(passes, mask=None) -> float:
    """The noise (module docstring) of the mean of independent ``passes`` of one render.

    ``passes``: (P, H, W, >= 3) with P >= 2, each rendered with its own seed; ``mask``: the
    pixels to measure over (default all).  Returns ``sqrt(mean_i s_i² / P) / mean_i Y_i``, with
    ``s_i²`` the unbiased variance of pixel i's luminance over the passes and ``Y_i`` that of
    their mean: the relative RMS noise of the mean image.  One pass's noise is √P times this.
    Its own relative sampling error is about ``1 / sqrt(2 N (P - 1))`` over N pixels
    (Gaussian noise).
    """
    passes = np.asarray(passes)
    lum = luminance(passes)
    if lum.ndim != 3 or lum.shape[0] < 2:
        raise UsageError(f"noise_from_passes(): passes must be (P, H, W, 3) with P >= 2, got "
                         f"shape {np.shape(passes)}")
    m = np.ones(lum.shape[1:], bool) if mask is None else np.asarray(mask, bool)
    if not m.any():
        raise InputError("the mask selects no pixel")
    var_mean = lum.var(axis=0, ddof=1)[m] / lum.shape[0]
    mean = float(luminance(passes[..., :3].mean(axis=0))[m].mean())  # of the mean image
    if not mean > 0:
        raise InputError(f"the passes' mean luminance is {mean:.6g}, not positive: a relative "
                         f"noise is undefined")
    return float(np.sqrt(np.mean(var_mean)) / mean)


@dataclasses.dataclass(frozen=True)
class NoiseCheck:
    """The rel-rmse check with noise (module docstring): the combined ``noise`` of the two
    images (``image_noise``, ``reference_noise``), the ``excess`` beyond it and the most that
    passes (``excess_limit``), the relative mean ``shift`` and its limit, and the verdict."""

    image_noise: float
    reference_noise: float
    noise: float
    excess: float
    excess_limit: float
    shift: float
    shift_limit: float
    passed: bool


def noise_check(a: np.ndarray, b: np.ndarray, image_noise: float, reference_noise: float,
                tol: float, mask=None) -> NoiseCheck:
    """Image ``a`` against reference ``b`` with their noise figures (module docstring)."""
    la, lb = _luminances(a, b, mask)
    mean = float(np.mean(lb))
    n = math.hypot(image_noise, reference_noise)
    if np.array_equal(la, lb):  # identical images always pass, whatever the reference holds
        return NoiseCheck(image_noise=image_noise, reference_noise=reference_noise, noise=n,
                          excess=0.0, excess_limit=tol, shift=0.0, shift_limit=tol, passed=True)
    if not mean > 0:
        raise InputError(f"the reference's mean luminance is {mean:.6g}, not positive: a "
                         f"relative RMSE is undefined (use metric='psnr' or 'max-rel')")
    d = (la - lb) / mean
    err2 = float(np.mean(d ** 2))
    excess = math.sqrt(max(0.0, err2 - n * n))
    shift = float(np.mean(d))
    # the standard error of err² under noise alone: measured from the pixels, but never more
    # than noise of at most NOISE_SPREAD could give (a real difference also spreads d²)
    measured = float(np.std(d ** 2, ddof=1)) / math.sqrt(d.size) if d.size > 1 else 0.0
    se = min(measured, n * n * math.sqrt(2 * NOISE_SPREAD / d.size))
    excess_limit = math.sqrt(tol * tol + SIGMAS * se)
    shift_limit = tol + SIGMAS * n / math.sqrt(d.size)
    passed = excess <= excess_limit and abs(shift) <= shift_limit
    return NoiseCheck(image_noise=image_noise, reference_noise=reference_noise, noise=n,
                      excess=excess, excess_limit=excess_limit, shift=shift,
                      shift_limit=shift_limit, passed=passed)


@dataclasses.dataclass(frozen=True)
class Diff:
    """A regression check's verdict: ``metric``'s ``value`` against ``tol``, and whether it
    ``passed`` (:func:`passes`; with a noise, :func:`noise_check`'s verdict, in ``noise``)."""

    metric: str
    value: float
    tol: float
    passed: bool
    noise: NoiseCheck | None = None


def mask_from_image(img: np.ndarray) -> np.ndarray:
    """A mask EXR selects pixels whose luminance is > 0.5."""
    return luminance(img) > 0.5


def diff_files(image, reference, metric: str = "rel-rmse", mask=None, diff_image=None,
               tol: float | None = None, noise: float | None = None) -> Diff:
    """The regression check of two image files, as ``shbake diff`` runs it.

    Parameters
    ----------
    image, reference : str or os.PathLike
        Image files of one size (any registered format).
    metric : str
        A name in :data:`METRICS`.
    mask : str or os.PathLike, optional
        An image whose pixels with luminance > 0.5 are compared.
    diff_image : str or os.PathLike, optional
        Write IMAGE - REFERENCE here (atomically), in the format of its extension
        (:mod:`shbake.images`); a ``.png`` preview shows |IMAGE - REFERENCE| (a preview holds
        no negative values), tone-mapped as :mod:`shbake.png` states.
    tol : float, optional
        The threshold (default: the metric's :data:`DEFAULT_TOL`; :func:`check_tol`).
    noise : float, optional
        rel-rmse only: the noise of ``image`` (module docstring), which overrides the one it
        records.  Each image's noise is, in order: given here (``image``), recorded in its own
        header, else the other image's (two renders of one recipe).  Without any, the plain
        rule.

    Returns
    -------
    Diff
        The metric's value, the tolerance and the verdict (with the noise check, if any).

    Raises
    ------
    UsageError
        A bad ``metric``, ``tol`` or ``noise``, a noise for psnr or max-rel, or a
        ``diff_image`` extension no format writes (before any file is read).
    InputError
        Unreadable files, or sizes that differ.
    OutputError
        ``diff_image`` cannot be written.
    """
    tol = check_tol(metric, tol)
    if noise is not None:
        noise = check_noise(noise)
        if metric != "rel-rmse":
            raise UsageError(f"noise= applies to metric=rel-rmse only, not metric={metric}: "
                             f"noise does not subtract from a peak or a maximum")
    if diff_image is not None:
        fmt = format_for_output(diff_image, "diff_image")
        check_distinct({"diff_image=": diff_image}, [image, reference, mask])
        check_writable(diff_image)
    ia, ib = (read_image(p) for p in (image, reference))
    a, b = ia.pixels, ib.pixels
    m = None
    if mask is not None:
        m = mask_from_image(read_image(mask).pixels)
        if m.shape != a.shape[:2]:
            raise InputError(f"{mask}: mask is {m.shape[1]}x{m.shape[0]}, images are "
                             f"{a.shape[1]}x{a.shape[0]}")
    na = nb = check = None
    if metric == "rel-rmse":  # each image's noise: given, recorded, else the other's
        na = recorded_noise(ia) if noise is None else noise
        nb = recorded_noise(ib)
        na, nb = (nb if na is None else na), (na if nb is None else nb)
    try:
        value = _metric(a, b, metric, m)
        if na is not None:
            check = noise_check(a, b, na, nb, tol, m)
    except InputError as e:
        raise InputError(f"{os.fspath(reference)}: {e}") from None
    if diff_image is not None:
        write_image(diff_image, np.abs(a - b) if fmt == "png" else a - b, format=fmt)
    return Diff(metric=metric, value=value, tol=tol, noise=check,
                passed=passes(value, metric, tol) if check is None else check.passed)


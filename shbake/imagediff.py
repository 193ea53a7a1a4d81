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


def metric(a: np.ndarray, b: np.ndarray, name: str = "rel-rmse", mask=None) -> float:
    """The metric ``name`` of image ``a`` against reference ``b`` (module docstring)."""
    if name not in METRICS:
        raise UsageError(f"metric(): name must be one of {', '.join(METRICS)}, got {name!r}")
    if a.shape[:2] != b.shape[:2]:
        raise InputError(f"images differ in size: {a.shape[1]}x{a.shape[0]} vs "
                         f"{b.shape[1]}x{b.shape[0]}")
    m = np.ones(a.shape[:2], bool) if mask is None else np.asarray(mask, bool)
    if not m.any():
        raise InputError("the mask selects no pixel")
    la, lb = luminance(a)[m], luminance(b)[m]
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


@dataclasses.dataclass(frozen=True)
class Diff:
    """A regression check's verdict: ``metric``'s ``value`` against ``tol``, and whether it
    ``passed`` (:func:`passes`)."""

    metric: str
    value: float
    tol: float
    passed: bool


def mask_from_image(img: np.ndarray) -> np.ndarray:
    """A mask EXR selects pixels whose luminance is > 0.5."""
    return luminance(img) > 0.5


def diff_files(image, reference, metric: str = "rel-rmse", mask=None, diff_image=None,
               tol: float | None = None) -> Diff:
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

    Returns
    -------
    Diff
        The metric's value, the tolerance and the verdict.

    Raises
    ------
    UsageError
        A bad ``metric`` or ``tol``, or a ``diff_image`` extension no format writes (before
        any file is read).
    InputError
        Unreadable files, or sizes that differ.
    OutputError
        ``diff_image`` cannot be written.
    """
    tol = check_tol(metric, tol)
    if diff_image is not None:
        fmt = format_for_output(diff_image, "diff_image")
        check_distinct({"diff_image=": diff_image}, [image, reference, mask])
        check_writable(diff_image)
    a, b = (read_image(p).pixels for p in (image, reference))
    m = None
    if mask is not None:
        m = mask_from_image(read_image(mask).pixels)
        if m.shape != a.shape[:2]:
            raise InputError(f"{mask}: mask is {m.shape[1]}x{m.shape[0]}, images are "
                             f"{a.shape[1]}x{a.shape[0]}")
    try:
        value = _metric(a, b, metric, m)
    except InputError as e:
        raise InputError(f"{os.fspath(reference)}: {e}") from None
    if diff_image is not None:
        write_image(diff_image, np.abs(a - b) if fmt == "png" else a - b, format=fmt)
    return Diff(metric=metric, value=value, tol=tol, passed=passes(value, metric, tol))


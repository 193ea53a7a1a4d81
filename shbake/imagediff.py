"""Image regression metrics for pipelines: compare two HDR images, optionally under a mask.

All metrics are on luminance (Rec.709 Y) of the masked pixels:

* ``rel-rmse``: sqrt(mean((a - b)²)) / mean(b)   (b is the reference); pass if <= tol.
* ``psnr``: 10 log10(max(b)² / mean((a - b)²)) in dB; pass if >= tol.
* ``max-rel``: max |a - b| / max(b, 1e-3·mean(b)); pass if <= tol.
"""

from __future__ import annotations

import math

import numpy as np

from .compare import luminance
from .errors import InputError

METRICS = ("rel-rmse", "psnr", "max-rel")
DEFAULT_TOL = {"rel-rmse": 0.01, "psnr": 40.0, "max-rel": 0.05}


def metric(a: np.ndarray, b: np.ndarray, name: str = "rel-rmse", mask=None) -> float:
    """The metric ``name`` of image ``a`` against reference ``b`` (module docstring)."""
    if name not in METRICS:
        raise ValueError(f"metric(): name must be one of {', '.join(METRICS)}, got {name!r}")
    if a.shape[:2] != b.shape[:2]:
        raise InputError(f"images differ in size: {a.shape[1]}x{a.shape[0]} vs "
                         f"{b.shape[1]}x{b.shape[0]}")
    m = np.ones(a.shape[:2], bool) if mask is None else np.asarray(mask, bool)
    if not m.any():
        raise InputError("the mask selects no pixel")
    la, lb = luminance(a)[m], luminance(b)[m]
    mse = float(np.mean((la - lb) ** 2))
    if name == "rel-rmse":
        return math.sqrt(mse) / float(np.mean(lb))
    if name == "psnr":
        return math.inf if mse == 0 else 10.0 * math.log10(float(lb.max()) ** 2 / mse)
    floor = 1e-3 * float(np.mean(lb))
    return float(np.max(np.abs(la - lb) / np.maximum(lb, floor)))


def passes(value: float, name: str, tol: float) -> bool:
    return value >= tol if name == "psnr" else value <= tol


def mask_from_image(img: np.ndarray) -> np.ndarray:
    """A mask EXR selects pixels whose luminance is > 0.5."""
    return luminance(img) > 0.5

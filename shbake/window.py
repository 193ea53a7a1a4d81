"""Diagnostics of band-limited irradiance, and deringing windows.

Diagnostics (every bake records them): the minimum of E over the sphere and where it is, the
fraction of the sphere where E < 0, and the truncation error of E predicted from the map's
higher bands.

* The minimum is found robustly: E at 16384 Fibonacci-sphere points, then a local refinement from
  the 8 lowest.  Each seed is refined by shrinking caps: 64 points on a cap of radius r around
  the best point, keep the best, halve r, 30 times (r from 2° to ~1e-9 rad).
* The negative fraction is the share of those evenly spread points (each stands for 4π/16384
  sr) where E < 0.
* Truncation: with coefficients to l_high = max(8, 2·l_max + 4) > l_max from the same projection
  (:func:`diagnostic_order`), the RMS over the
  sphere of E_{<=l_high} - E_{<=l_max} is sqrt(Σ_{l_max<l<=l_high} Â_l² Σ_m |L_lm|² / 4π)
  (orthonormality), relative to the mean E = Â_0 L_00 / (2√π).

Windows scale each band l by w_l (never per m, so they commute with rotation) [2, §4]:

* ``hann``:     w_l = (1 + cos(π l / (L+1))) / 2
* ``lanczos``:  w_l = sinc(π l / (L+1))  (the σ-factor)
* ``sloan:λ``:  w_l = 1 / (1 + λ l² (l+1)²), the minimiser of ∫(f - g)² + λ ∫(∇²g)² over
  band-limited g (∇² Y_lm = -l(l+1) Y_lm) [2]
* ``auto``:     the weakest Sloan window, i.e. the smallest λ (by bisection) that makes
  min E >= 0, for any l_max.

Each window's cost is reported: the RMS over the sphere of the windowed E against the
unwindowed high-order E of the same map (Parseval, as above), relative to the mean E.

References
----------
[1] R. Ramamoorthi, P. Hanrahan. An Efficient Representation for Irradiance Environment Maps.
    SIGGRAPH 2001 (Â_l).
[2] P.-P. Sloan. Stupid Spherical Harmonics (SH) Tricks. GDC 2008, "Windowing" (Hann, Lanczos,
    and the Laplacian-penalty window).
"""

from __future__ import annotations

import math

import numpy as np

import dataclasses

from .basis import sh_eval_np
from .color import luminance_coeffs
from .errors import UsageError
from .irradiance import a_hat_per_index
from .reconstruct import eval_sh


@dataclasses.dataclass(frozen=True)
class Window:
    """A registered window: ``name``, its parameter's name (``sloan:<lambda>``) if it takes
    one, a one-line ``summary``, and ``weights(l_max, param)`` → w_l (None for ``auto``, which
    chooses Sloan's λ itself)."""

    name: str
    summary: str
    weights: object = None
    param: str | None = None

    @property
    def usage(self) -> str:
        return f"{self.name}:<{self.param}>" if self.param else self.name


def _ls(l_max):
    return np.arange(l_max + 1, dtype=np.float64)


#: The windows, in the order the help text lists them (module docstring).
WINDOWS = {w.name: w for w in (
    Window("none", "no window (default)", lambda l_max, p: np.ones(l_max + 1)),
    Window("hann", "w_l = (1 + cos(pi l / (L+1))) / 2",
           lambda l_max, p: 0.5 * (1 + np.cos(math.pi * _ls(l_max) / (l_max + 1)))),
    Window("lanczos", "w_l = sinc(pi l / (L+1)), the sigma factor",
           lambda l_max, p: np.sinc(_ls(l_max) / (l_max + 1))),  # numpy: sin(πx)/(πx)
    Window("sloan", "Sloan's Laplacian penalty, w_l = 1 / (1 + lambda l^2 (l+1)^2)",
           lambda l_max, p: 1.0 / (1.0 + p * _ls(l_max) ** 2 * (_ls(l_max) + 1) ** 2),
           param="lambda"),
    Window("auto", "the weakest Sloan window (smallest lambda) with E >= 0 everywhere"),
)}


@dataclasses.dataclass(frozen=True)
class Spec:
    """A parsed window specification: the registered window and its parameter."""

    window: Window
    param: float | None = None

    @property
    def name(self) -> str:
        return self.window.name

    @property
    def text(self) -> str:
        return f"{self.name}:{self.param:.6g}" if self.param is not None else self.name


def names() -> tuple:
    """The window specifications the command line accepts, as written in its help."""
    return tuple(w.usage for w in WINDOWS.values())


def help_text() -> str:
    return ", ".join(names())


def parse(spec: str, l_max: int | None = None) -> Spec:
    """Parse ``none``, ``hann``, ``lanczos``, ``sloan:<lambda>`` or ``auto``.

    Parameters
    ----------
    spec : str
        The window as written on the command line.
    l_max : int, optional
        Unused; kept so that callers can validate before any work.

    Returns
    -------
    Spec
        The window and its parameter.

    Raises
    ------
    UsageError
        An unknown window, a missing or bad parameter.
    """
    text = str(spec)
    name, _, arg = text.partition(":")
    w = WINDOWS.get(name)
    if w is None:
        raise UsageError(f"window must be one of {help_text()}, got {text!r}")
    if w.param is None:
        if arg:
            raise UsageError(f"window {name} takes no parameter, got {text!r}")
        return Spec(w)
    try:
        value = float(arg)
    except ValueError:
        value = float("nan")
    if not (value >= 0 and math.isfinite(value)):
        raise UsageError(f"window: {w.usage} needs a finite {w.param} >= 0, got {text!r}")
    return Spec(w, value)


def apply(spec: Spec, coeffs: np.ndarray, high: np.ndarray) -> dict:
    """The window record of a bake: the weights for ``coeffs`` (``auto`` chooses λ from them)
    and the cost against the unwindowed ``high``-order E (module docstring)."""
    l_max = math.isqrt(len(coeffs)) - 1
    chosen = spec
    info = {"type": spec.name}
    if spec.name == "auto":
        lam = auto_lambda(coeffs)
        chosen = Spec(WINDOWS["sloan"], lam)
        info["lambda"] = lam
    weights = chosen.window.weights(l_max, chosen.param)
    info.update(spec=chosen.text, weights=[float(w) for w in weights],
                cost_rel_rmse=window_cost(high, l_max, weights))
    return info


def high_order(l_max: int) -> int:
    """The reference order of ``shbake compare`` (which renders anyway): max(16, 3·l_max)."""
    from .conventions import L_MAX_LIMIT

    return min(L_MAX_LIMIT, max(16, 3 * l_max))


def diagnostic_order(l_max: int) -> int:
    """The order every bake projects to for its truncation figure: max(8, 2·l_max + 4).

    Â_l falls like l^-2.5, so for l_max 2 the bands above 8 hold at most ~4 % of the truncation
    MSE even for a point-like sun (Σ Â_l²(2l+1) over l = 9..16 vs 3..8), i.e. the figure is
    low by at most ~2 %; at 16 bands the projection of a 4096×2048 map took 3× as long."""
    from .conventions import L_MAX_LIMIT

    return min(L_MAX_LIMIT, max(8, 2 * l_max + 4))


def diagnose(high: np.ndarray, l_max: int, weights: np.ndarray | None = None) -> dict:
    """The diagnostics dict of coefficients ``high`` (to l_high) used up to l_max with window
    ``weights`` (None: no window)."""
    w = np.ones(l_max + 1) if weights is None else weights
    rad = high[: (l_max + 1) ** 2] * per_index(w)[:, None]
    mins, dirs, neg = minimum(rad * a_hat_per_index(l_max)[:, None])
    l_high = math.isqrt(len(high)) - 1
    return {"min_irradiance": mins, "min_direction": dirs, "negative_fraction": neg,
            "truncation_rel_rmse": window_cost(high, l_max, np.ones(l_max + 1))
            if l_high > l_max else None,
            "l_high": l_high, "measure": "luminance (Rec.709) for the RMS figures; per channel "
                                         "for min and negative fraction"}
N_DENSE = 16384


def fibonacci_sphere(n: int) -> np.ndarray:
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    r = np.sqrt(1 - z * z)
    phi = math.pi * (3 - math.sqrt(5)) * k
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)


def _cap(center: np.ndarray, radius: float, n: int = 64) -> np.ndarray:
    """n points on a cap of angular radius ``radius`` around each centre (M, 3) → (M, n, 3)."""
    k = np.arange(n) + 0.5
    ang = radius * np.sqrt(k / n)
    phi = math.pi * (3 - math.sqrt(5)) * k
    t = np.where(np.abs(center[:, 2:3]) < 0.9, [[0, 0, 1.0]], [[1.0, 0, 0]])
    u = np.cross(center, t)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(center, u)
    d = (np.cos(ang)[None, :, None] * center[:, None, :]
         + np.sin(ang)[None, :, None] * (np.cos(phi)[None, :, None] * u[:, None, :]
                                         + np.sin(phi)[None, :, None] * v[:, None, :]))
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def minimum(e_coeffs: np.ndarray, seeds: int = 8, steps: int = 30):
    """(min E, direction, negative fraction) per channel of irradiance coefficients (N, C)."""
    l_max = math.isqrt(len(e_coeffs)) - 1
    dense = fibonacci_sphere(N_DENSE)
    e = eval_sh(e_coeffs, dense)  # (Q, C)
    mins, dirs = [], []
    for c in range(e.shape[1]):
        order = np.argsort(e[:, c])[:seeds]
        best = dense[order]
        val = e[order, c]
        r = math.radians(2.0)
        for _ in range(steps):
            cand = np.concatenate([best[:, None, :], _cap(best, r)], axis=1)  # keep the centre
            vals = (sh_eval_np(cand.reshape(-1, 3), l_max) @ e_coeffs[:, c]).reshape(cand.shape[:2])
            pick = vals.argmin(axis=1)
            best = cand[np.arange(len(best)), pick]
            val = vals[np.arange(len(best)), pick]
            r *= 0.5
        k = int(val.argmin())
        mins.append(float(val[k]))
        dirs.append([float(v) for v in best[k]])
    return mins, dirs, [float(np.mean(e[:, c] < 0)) for c in range(e.shape[1])]


def window_weights(spec: str, l_max: int) -> np.ndarray:
    """w_l for l = 0..l_max of a window spec with its parameter (not ``auto``).

    Parameters
    ----------
    spec : str
        ``none``, ``hann``, ``lanczos`` or ``sloan:<lambda>``.
    l_max : int
        Highest band.

    Returns
    -------
    numpy.ndarray
        (l_max + 1,) weights.

    Raises
    ------
    UsageError
        An unknown spec, or ``auto`` (it depends on the coefficients: use :func:`apply`).
    """
    s = parse(spec)
    if s.window.weights is None:
        raise UsageError("window auto depends on the coefficients: bake(window='auto') chooses it")
    return s.window.weights(l_max, s.param)


def per_index(weights: np.ndarray) -> np.ndarray:
    l_max = len(weights) - 1
    return np.repeat(weights, 2 * np.arange(l_max + 1) + 1)


def window_cost(high: np.ndarray, l_max: int, weights: np.ndarray) -> float:
    """RMS over the sphere of E_windowed(<= l_max) - E(<= l_high), relative to mean E (luminance)."""
    lum = luminance_coeffs(high)
    n = len(lum)
    l_high = math.isqrt(n) - 1
    w = np.zeros(n)
    w[: (l_max + 1) ** 2] = per_index(weights)
    a = a_hat_per_index(l_high)
    mse = float(np.sum((a * (1 - w) * lum) ** 2)) / (4 * math.pi)
    mean_e = a[0] * lum[0] / (2 * math.sqrt(math.pi))
    return math.sqrt(mse) / mean_e if mean_e > 0 else float("nan")


def auto_lambda(radiance: np.ndarray, tol: float = 1e-3) -> float:
    """Smallest λ of Sloan's window with min E >= 0 in every channel (0 if none is needed)."""
    l_max = math.isqrt(len(radiance)) - 1
    a = a_hat_per_index(l_max)[:, None]

    def min_e(lam):
        w = per_index(window_weights(f"sloan:{lam}", l_max))[:, None]
        return min(minimum(radiance * a * w, seeds=4, steps=20)[0])

    if min_e(0.0) >= 0:
        return 0.0
    if radiance[0].min() <= 0:
        raise UsageError("window auto: the map's mean radiance is not positive in every channel, "
                         "so no window can make E >= 0")
    hi = 1e-4
    while min_e(hi) < 0:
        hi *= 4
        if hi > 1e6:
            raise UsageError("window auto: no Sloan window up to lambda 1e6 makes E >= 0")
    lo = hi / 4 if hi > 1e-4 else 0.0
    while hi - lo > tol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if min_e(mid) >= 0 else (mid, hi)
    return hi

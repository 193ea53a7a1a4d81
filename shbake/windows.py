"""Deringing windows: a registry of per-band weights w_l that tame the ringing of truncated SH.

A window scales each band l by w_l (never per m, so it commutes with rotation) [2, §4]:

* ``hann``:     w_l = (1 + cos(π l / (L+1))) / 2
* ``lanczos``:  w_l = sinc(π l / (L+1))  (the σ-factor)
* ``sloan:λ``:  w_l = 1 / (1 + λ l² (l+1)²), the minimiser of ∫(f - g)² + λ ∫(∇²g)² over
  band-limited g (∇² Y_lm = -l(l+1) Y_lm) [2]
* ``auto``:     the weakest Sloan window, i.e. the smallest λ (by bisection) that makes
  min E >= 0, for any l_max (min E of E_lm = Â_l w_l L_lm [1], by
  :func:`shbake.diagnostics.minimum`).

Each window's cost is reported: the RMS over the sphere of the windowed E against the
unwindowed high-order E of the same map (Parseval, :func:`shbake.diagnostics.window_cost`),
relative to the mean E.

References
----------
[1] R. Ramamoorthi, P. Hanrahan. An Efficient Representation for Irradiance Environment Maps.
    SIGGRAPH 2001 (Â_l).
[2] P.-P. Sloan. Stupid Spherical Harmonics (SH) Tricks. GDC 2008, "Windowing" (Hann, Lanczos,
    and the Laplacian-penalty window).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .conventions import per_index
from .diagnostics import NO_MEAN, minimum, window_cost
from .provenance import WindowReport
from .errors import UsageError
from .irradiance import a_hat_per_index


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


def _sloan(l_max: int, lam: float) -> np.ndarray:
    """w_l = 1 / (1 + λ l² (l+1)²); a λ near float64's maximum gives w_l = 0 for l > 0, quietly
    (the product overflowing to inf is the right limit, not a warning for the user)."""
    with np.errstate(over="ignore"):
        return 1.0 / (1.0 + lam * _ls(l_max) ** 2 * (_ls(l_max) + 1) ** 2)


#: The windows, in the order the help text lists them (module docstring).
WINDOWS = {w.name: w for w in (
    Window("none", "no window (default)", lambda l_max, p: np.ones(l_max + 1)),
    Window("hann", "w_l = (1 + cos(pi l / (L+1))) / 2",
           lambda l_max, p: 0.5 * (1 + np.cos(math.pi * _ls(l_max) / (l_max + 1)))),
    Window("lanczos", "w_l = sinc(pi l / (L+1)), the sigma factor",
           lambda l_max, p: np.sinc(_ls(l_max) / (l_max + 1))),  # numpy: sin(πx)/(πx)
    Window("sloan", "Sloan's Laplacian penalty, w_l = 1 / (1 + lambda l^2 (l+1)^2)",
           lambda l_max, p: _sloan(l_max, p),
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


def apply(spec: Spec, coeffs: np.ndarray, high: np.ndarray) -> WindowReport:
    """The window record of a bake: the weights for ``coeffs`` (``auto`` chooses λ from them)
    and the cost against the unwindowed ``high``-order E (module docstring)."""
    l_max = math.isqrt(len(coeffs)) - 1
    chosen, lam = spec, None
    if spec.name == "auto":
        lam = auto_lambda(coeffs)
        chosen = Spec(WINDOWS["sloan"], lam)
    weights = chosen.window.weights(l_max, chosen.param)
    cost = window_cost(high, l_max, weights)
    return WindowReport(type=spec.name, lambda_=lam, spec=chosen.text, weights=weights,
                        cost_rel_rmse=cost, cost_rel_rmse_reason=None if cost is not None
                        else NO_MEAN)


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

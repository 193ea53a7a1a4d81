"""The frozen result of a bake: SH coefficients that carry their conventions."""

from __future__ import annotations

import dataclasses
import math
import types

import numpy as np

from . import conventions as cv
from .errors import UsageError
from .frames import check_rotation, rotate_coeffs
from .irradiance import irradiance_coeffs
from .lights import Light, irradiance_of
from .provenance import Diagnostics, Source, plain
from .reconstruct import as_directions, eval_sh
from .settings import check_pixels


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class SH:
    """Radiance SH coefficients of one lighting environment, with their conventions.

    Frozen: the arrays are read-only, and ``source``/``diagnostics`` are frozen records
    (:mod:`shbake.provenance`): nothing changes what a result writes.

    Parameters
    ----------
    radiance : array_like
        (N, 3), N = (l_max+1)², ``L_lm = ∫ L Y_lm dω`` in the basis, order and frame of
        :mod:`shbake.conventions`.
    frame, basis, order : str
        The conventions (shbake's own by default; recorded in the JSON).
    source : shbake.provenance.Source or dict
        Where the lighting came from (path, layout, policies, projection, variant); a dict is
        read as the JSON's ``source`` object (validated, unknown keys kept).
    std_error : array_like, optional
        For Monte-Carlo estimates (probes): the standard error of every coefficient.
    diagnostics : shbake.provenance.Diagnostics or dict, optional
        What :func:`shbake.bake` recorded (:mod:`shbake.diagnostics`); a dict is read as the
        JSON's ``diagnostics`` object.
    lights : tuple of shbake.lights.Light
        Directional lights taken out of the map (``bake(lights=...)``, :mod:`shbake.lights`):
        the SH then hold the rest, and irradiance is the SH term plus Σ E⊥ max(0, n·s).

    Raises
    ------
    UsageError
        A radiance array that is not ((l_max+1)², 3), a std_error of another shape, or lights
        that are not :class:`shbake.lights.Light`.
    """

    radiance: np.ndarray
    frame: str = cv.FRAME
    basis: str = cv.BASIS
    order: str = cv.ORDER
    source: Source = dataclasses.field(default_factory=Source)
    std_error: np.ndarray | None = None
    diagnostics: Diagnostics | None = None  # see shbake.diagnostics; recorded by bake()
    lights: tuple = ()

    def __post_init__(self):
        lights = tuple(self.lights)
        if not all(isinstance(x, Light) for x in lights):
            raise UsageError("SH(): lights must be shbake.lights.Light values")
        object.__setattr__(self, "lights", lights)
        rad = _frozen(self.radiance)
        n = rad.shape[0] if rad.ndim == 2 else 0
        if rad.ndim != 2 or rad.shape[1] != 3 or math.isqrt(n) ** 2 != n or n == 0:
            raise UsageError(f"SH(): radiance must have shape ((l_max+1)**2, 3), got {rad.shape}")
        object.__setattr__(self, "radiance", rad)
        if self.diagnostics is not None and not isinstance(self.diagnostics, Diagnostics):
            object.__setattr__(self, "diagnostics",
                               Diagnostics.from_dict(plain(self.diagnostics), "SH()", "diagnostics"))
        if self.std_error is not None:
            se = _frozen(self.std_error)
            if se.shape != rad.shape:
                raise UsageError(f"SH(): std_error must have the shape of radiance {rad.shape}, "
                                 f"got {se.shape}")
            object.__setattr__(self, "std_error", se)
        if not isinstance(self.source, Source):
            object.__setattr__(self, "source", Source.from_dict(plain(self.source), "SH()", "source"))

    @property
    def l_max(self) -> int:
        return math.isqrt(self.radiance.shape[0]) - 1

    @property
    def irradiance(self) -> np.ndarray:
        """E_lm = Â_l L_lm, (N, 3) float64 (read-only)."""
        return _frozen(irradiance_coeffs(self.radiance))

    def eval(self, dirs) -> np.ndarray:
        """Reconstructed radiance Σ L_lm Y_lm(d) (the SH part: the lights are deltas).

        Parameters
        ----------
        dirs : array_like
            Directions (..., 3), normalized here.

        Returns
        -------
        numpy.ndarray
            (..., 3) float64.

        Raises
        ------
        InputError
            Zero or non-finite directions, or a last axis that is not 3.
        """
        return eval_sh(self.radiance, as_directions(dirs, "SH.eval()"))

    def irradiance_at(self, normals) -> np.ndarray:
        """Irradiance E(n) = Σ Â_l L_lm Y_lm(n) + Σ_lights E⊥ max(0, n·s).

        Parameters
        ----------
        normals : array_like
            Normals (..., 3), normalized here.

        Returns
        -------
        numpy.ndarray
            (..., 3) float64.

        Raises
        ------
        InputError
            Zero or non-finite normals, or a last axis that is not 3.
        """
        n = as_directions(normals, "SH.irradiance_at()")
        e = eval_sh(irradiance_coeffs(self.radiance), n)
        if self.lights:
            e = e + irradiance_of(self.lights, n)
        return e

    def irradiance_map(self, width: int, height: int | None = None) -> np.ndarray:
        """E(n) at every texel direction of a width×height lat-long map.

        Parameters
        ----------
        width : int
            The map's width.
        height : int, optional
            Its height (>= 3); default width // 2, the 2:1 lat-long.

        Returns
        -------
        numpy.ndarray
            (height, width, 3) float32.

        Raises
        ------
        UsageError
            A size below 1×3.
        """
        if height is None:
            height = width // 2
        if width < 1 or height < cv.MIN_ROWS:
            raise UsageError(f"SH.irradiance_map(): size must be at least 1x{cv.MIN_ROWS}, "
                             f"got {width}x{height}")
        check_pixels(width * height, f"SH.irradiance_map(): {width}x{height}")
        return self.irradiance_at(cv.latlong_directions(width, height)).astype(np.float32)

    def rotated(self, r) -> "SH":
        """The lighting rotated by R: f'(ω) = f(R⁻¹ω), as Mitsuba's envmap with ``to_world = R``.

        ``source.rotation`` records the total rotation; standard errors are dropped (rotating them
        needs the coefficients' covariance); the minimum's direction and the lights rotate with
        the lighting.

        Parameters
        ----------
        r : array_like
            A (3, 3) rotation.

        Returns
        -------
        SH
            A new result.

        Raises
        ------
        UsageError
            ``r`` is not a rotation.
        """
        m = check_rotation(r, "SH.rotated()")
        if m.ndim != 2:
            raise UsageError(f"SH.rotated(): R must have shape (3, 3), got {m.shape}")
        prev = self.source.rotation
        total = m if prev is None else m @ np.array(prev)
        # rotated standard errors would need the coefficients' covariance: dropped; the
        # minimum's direction rotates with the lighting, its value does not change
        diag = None if self.diagnostics is None else self.diagnostics.rotated(m)
        return dataclasses.replace(self, radiance=rotate_coeffs(self.radiance, m), std_error=None,
                                   diagnostics=diag, lights=tuple(x.transformed(m) for x in self.lights),
                                   source=self.source.with_(rotation=total.tolist()))

    def truncated(self, l_max: int) -> "SH":
        """The same lighting band-limited to ``l_max``: an exact prefix of the coefficients.

        Parameters
        ----------
        l_max : int
            In [0, self.l_max].

        Returns
        -------
        SH
            A new result without diagnostics.

        Raises
        ------
        UsageError
            l_max out of range.
        """
        cv.check_l_max(l_max, "SH.truncated()")
        if l_max > self.l_max:
            raise UsageError(f"SH.truncated(): l_max must be in [0, {self.l_max}], got {l_max}")
        n = cv.n_coeffs(l_max)
        se = None if self.std_error is None else self.std_error[:n]
        return dataclasses.replace(self, radiance=self.radiance[:n], std_error=se, diagnostics=None)

    def __repr__(self) -> str:
        lights = f", lights={len(self.lights)}" if self.lights else ""
        return (f"SH(l_max={self.l_max}, frame={self.frame!r}, "
                f"L00={np.array2string(self.radiance[0], precision=5)}{lights})")

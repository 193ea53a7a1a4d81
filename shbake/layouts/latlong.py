"""The lat-long layout: Mitsuba's ``envmap`` mapping, bilinear texels, projected exactly.

Mapping and interpolant: :mod:`shbake.conventions` (lat-long rows); projection:
:mod:`shbake.project`.  A lat-long map is 2:1 with at least ``conventions.MIN_ROWS`` rows.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .. import conventions as cv
from ..errors import InputError
from ..project import project_latlong
from .core import Environment, Layout, _near


@dataclasses.dataclass(frozen=True)
class LatLong(Environment):
    """A decoded lat-long map in Mitsuba's envmap mapping (:mod:`shbake.conventions`).

    Parameters
    ----------
    image : numpy.ndarray
        (H, W, 3) float32, C-contiguous, linear Rec.709; 2:1, H >= 3.
    source : shbake.provenance.Source
        Where it came from (path, format, layout, conversions).
    """

    #: The model it is, and the projection that integrates it exactly (``source.projection``).
    model = "latlong"
    projection = "exact-bilinear"

    @property
    def width(self) -> int:
        return self.image.shape[1]

    @property
    def height(self) -> int:
        return self.image.shape[0]

    def radiance(self, dirs):
        d = np.asarray(dirs, dtype=np.float64)
        return cv.latlong_lookup(self.image, d[..., 0], d[..., 1], d[..., 2])

    def project(self, l_max: int) -> np.ndarray:
        return project_latlong(self.image, l_max)

    def project_counting(self, l_max: int, luminance_above: int | None = None) -> tuple:
        negatives = []
        coeffs = project_latlong(self.image, l_max, negatives, luminance_above)
        return coeffs, negatives[0]

    def row_solid_angles(self, rows=None) -> np.ndarray:
        """Solid angle of one texel of each row: its footprint (:mod:`shbake.conventions`), row j
        covering θ = π (j ± ½) / (H - 1) clipped to [0, π], times 2π / W.

        Parameters
        ----------
        rows : array_like, optional
            Row indices (default: every row).

        Returns
        -------
        numpy.ndarray
            float64 solid angles (sr), one per row asked for; W times their sum over all rows
            is 4π.

        Raises
        ------
        None
            Pure arithmetic.
        """
        h, w = self.height, self.width
        j = np.arange(h, dtype=np.float64) if rows is None else np.asarray(rows, np.float64)
        lo = np.clip(math.pi * (j - 0.5) / (h - 1), 0.0, math.pi)
        hi = np.clip(math.pi * (j + 0.5) / (h - 1), 0.0, math.pi)
        return 2.0 * math.pi / w * (np.cos(lo) - np.cos(hi))

    def texels(self):
        dirs = cv.latlong_directions(self.width, self.height)
        return dirs, np.broadcast_to(self.row_solid_angles()[:, None], dirs.shape[:2])

    def solid_angles(self):
        return np.broadcast_to(self.row_solid_angles()[:, None], (self.height, self.width))

    def texel(self, index):
        j, i = divmod(int(index), self.width)  # one row's solid angle: no need for every texel
        if not 0 <= j < self.height:
            raise IndexError(f"texel {index} outside a {self.width}x{self.height} map")
        u, v = cv.texel_uv(float(i), float(j), self.width, self.height)
        return np.array(cv.uv_to_dir(u, v), np.float64), float(self.row_solid_angles([j])[0])

    def texels_near(self, direction, radius):
        h, w = self.height, self.width
        theta0 = math.acos(max(-1.0, min(1.0, float(direction[1]))))
        j0 = max(0, int(math.floor((theta0 - radius) / math.pi * (h - 1))) - 1)
        j1 = min(h - 1, int(math.ceil((theta0 + radius) / math.pi * (h - 1))) + 1)
        rows = np.arange(j0, j1 + 1)
        i, j = np.meshgrid(np.arange(w, dtype=np.float64), rows.astype(np.float64))
        u, v = cv.texel_uv(i, j, w, h)
        dirs = np.stack(cv.uv_to_dir(u, v), axis=-1).reshape(-1, 3)
        omega = np.repeat(self.row_solid_angles(rows), w)
        index = (rows[:, None] * w + np.arange(w)[None, :]).ravel()
        return _near(dirs, omega, index, direction, radius)


def check_latlong_size(w: int, h: int, where: str) -> None:
    """A lat-long map is 2:1 with at least MIN_ROWS rows (see conventions)."""
    if h < cv.MIN_ROWS or w < 1:
        raise InputError(f"{where}: a lat-long map needs at least {cv.MIN_ROWS} rows (Mitsuba maps "
                         f"smaller images differently), got {w}x{h}")
    if w != 2 * h:
        raise InputError(f"{where}: a lat-long map is 2:1 (width = 2 x height), got {w}x{h}; "
                         f"shbake does not resample")


class LatLongLayout(Layout):
    name = "latlong"
    model = "latlong"
    ratio = (2, 1)
    envmap = "latlong"
    min_size = cv.MIN_ROWS

    def check_size(self, w, h, where):
        check_latlong_size(w, h, where)

    def size_of(self, w, h):
        return h

    def unpack(self, pixels, source):
        return LatLong(image=np.ascontiguousarray(pixels, dtype=np.float32), source=source)

    def target_shape(self, size):
        return (size, 2 * size)

    def default_size(self, pixels):
        return max(cv.MIN_ROWS, round(math.sqrt(pixels / 2)))

    def target(self, size, k, rows):
        off = (np.arange(k) + 0.5) / k
        h, w = size, 2 * size
        j = np.arange(h)[rows].astype(float)
        dv = 1.0 / (h - 1)
        v0 = np.maximum(j * dv - dv / 2, 0.0)
        v1 = np.minimum(j * dv + dv / 2, 1.0)
        v = v0[:, None] + (v1 - v0)[:, None] * off[None, :]  # (rows, k): the texel footprint
        u = (np.arange(w)[:, None] + off[None, :]) / w  # (cols, k)
        uu = np.broadcast_to(u[None, :, None, :], (len(j), w, k, k))
        vv = np.broadcast_to(v[:, None, :, None], (len(j), w, k, k))
        d = np.stack(cv.uv_to_dir(uu, vv), -1).reshape(len(j), w, k * k, 3)
        return d, np.ones(d.shape[:-1], bool)


LAYOUTS = {"latlong": LatLongLayout()}

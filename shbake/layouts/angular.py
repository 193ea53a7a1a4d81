"""The angular layout: Debevec's light-probe format, N×N, the sphere in the inscribed circle.

Mapping: :mod:`shbake.conventions` (angular map); projection: :mod:`shbake.texels`.  Pixels
whose centre is outside the circle are ignored (set to 0 on reading, no weight when sampled).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .. import conventions as cv
from ..errors import InputError
from ..texels import angular_solid_angles, project_angular
from .core import Environment, Layout, bilinear


def outside_mask(n: int) -> np.ndarray:
    """(n, n) True where an angular map's pixel centre is outside the circle."""
    u, v = cv.angular_pixel_uv(n)
    return np.hypot(u[None, :], v[:, None]) > 1.0


@dataclasses.dataclass(frozen=True)
class AngularMap(Environment):
    """An angular map (Debevec's light probe, :mod:`shbake.conventions`).

    Parameters
    ----------
    image : numpy.ndarray
        (N, N, 3) float32; pixels whose centre is outside the circle are 0 (ignored).
    source : shbake.provenance.Source
        Where it came from.
    """

    #: The model it is, and the projection that integrates it exactly (``source.projection``).
    model = "angular"
    projection = "exact-texel"

    @property
    def size(self) -> int:
        return self.image.shape[0]

    def radiance(self, dirs):
        d = np.asarray(dirs, dtype=np.float64)
        n = self.size
        u, v = cv.dir_to_angular(d[..., 0], d[..., 1], d[..., 2])
        return bilinear(self.image, (u + 1) * n / 2 - 0.5, (1 - v) * n / 2 - 0.5,
                        weight=(~outside_mask(n)).astype(np.float64))

    def texels(self):
        u, v = cv.angular_pixel_uv(self.size)
        uu, vv = np.meshgrid(u, v)
        return cv.angular_to_dir(uu, vv), angular_solid_angles(self.size)

    def project(self, l_max: int) -> np.ndarray:
        return project_angular(self.image, l_max)


class AngularLayout(Layout):
    name = "angular"
    model = "angular"
    min_size = 2

    def fits(self, w, h):
        return False  # a square could be one face: never chosen by shape alone

    def check_size(self, w, h, where):
        if w != h or w < 2:
            raise InputError(f"{where}: an angular map is square (at least 2x2), got {w}x{h}")

    def unpack(self, pixels, source):
        out = outside_mask(pixels.shape[0])
        src = source.with_(ignored_outside_circle=int(out.sum()))
        return AngularMap(image=np.where(out[..., None], np.float32(0), pixels), source=src)

    def target_shape(self, size):
        return (size, size)

    def default_size(self, pixels):
        return max(2, round(math.sqrt(pixels * 4 / math.pi)))

    def target(self, size, k, rows):
        n = size
        off = (np.arange(k) + 0.5) / k
        a = -1.0 + (np.arange(n)[:, None] + off[None, :]) * (2.0 / n)  # (n, k)
        j = np.arange(n)[rows]
        vv = 1.0 - (j[:, None] + off[None, :]) * (2.0 / n)
        u = np.broadcast_to(a[None, :, None, :], (len(j), n, k, k))
        v = np.broadcast_to(vv[:, None, :, None], (len(j), n, k, k))
        ok = (np.hypot(u, v) <= 1.0) & ~outside_mask(n)[j][:, :, None, None]
        return cv.angular_to_dir(u, v).reshape(len(j), n, k * k, 3), ok.reshape(len(j), n, k * k)


LAYOUTS = {"angular": AngularLayout()}

"""OpenEXR's cube-face environment map: an N×6N strip, the layout an EXR file's
``envmap = cube`` attribute declares [1].

* Faces +X, -X, +Y, -Y, +Z, -Z stacked top to bottom, face k in rows kN … kN + N - 1.
* Within a face, OpenEXR's ``CubeMap::direction`` puts pixel (column c, row r) of a face at
  ``a = 2c/(N-1) - 1``, ``b = 2r/(N-1) - 1`` and the direction
  ``+X: (1, -b, a)   -X: (-1, -b, -a)   +Y: (a, 1, -b)   -Y: (a, -1, b)
  +Z: (-a, -b, 1)   -Z: (a, -b, -1)``
  (in OpenEXR's frame, which is Mitsuba's: its lat-long map has +y up and +z at the centre,
  as Mitsuba's does).  Each face is therefore an OpenGL face (``conventions.CUBE_TABLE``)
  mirrored left–right (±X, ±Z) or top–bottom (±Y): ``conventions.EXR_CUBE_FLIPS``.
* Texel centres lie *on* the face edges (``/(N-1)``, not ``(i+½)/N``), so the texel grid is
  ``edge`` (:func:`shbake.texels.texel_edges`): every texel is the part of its face nearest its
  centre, the edge texels half and the corner texels a quarter of the others.

References
----------
[1] OpenEXR, ``ImfEnvmap.h`` / ``ImfEnvmap.cpp``: ``CubeMap::dataWindowForFace``,
    ``pixelPosition``, ``direction``.
"""

from __future__ import annotations

import numpy as np

from ..conventions import EXR_CUBE_FLIPS as FACE_FLIPS
from .cube import CubeLayout


def _flip(faces: np.ndarray) -> np.ndarray:
    """Stored ↔ OpenGL orientation of (6, N, N, C) faces (each flip is its own inverse)."""
    return np.ascontiguousarray(np.stack([np.flip(f, axis=a) for f, a in zip(faces, FACE_FLIPS)]))


class StripLayout(CubeLayout):
    name = "strip"
    ratio = (1, 6)
    envmap = "cube"
    grid = "edge"
    min_size = 2

    def unpack(self, pixels, source):
        n = pixels.shape[1]
        return self.cube(_flip(pixels.reshape(6, n, n, 3)), source)

    def pack(self, model):
        n = model.shape[1]
        return _flip(model).reshape(6 * n, n, model.shape[-1])


LAYOUTS = {"strip": StripLayout()}

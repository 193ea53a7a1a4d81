"""Exact projection of cube maps and angular maps: the SH basis integrated over every texel.

A texel's radiance is constant over its footprint on the sphere (:mod:`shbake.conventions`), so

    L_lm = Σ_texels L_texel · T_lm(texel),   T_lm(texel) = ∫_texel Y_lm(ω) dω,

with no resampling.  ``T`` is computed by a Gauss–Legendre product rule in the texel's own
plane coordinates, q×q nodes per texel, with the Jacobian of the mapping:

* cube face, canonical frame ``d = (sc, tc, 1)/ρ``, ``ρ² = 1 + sc² + tc²``: ``dω = dsc dtc / ρ³``
  [1, eq. for the projected area].  Each texel's node weights are then scaled so that they sum
  to the texel's solid angle in closed form, ``Ω = Σ ± atan2(a b, √(1 + a² + b²))`` over its
  corners [1], so a constant map is exact to rounding.  The six faces are the canonical face
  under the signed permutations M_f of the face table, so only one face's ``T`` is computed and
  ``L = Σ_f B(M_f) Σ_texels T · L_f`` with the exact band matrices ``Y_l(M d) = B_l(M) Y_l(d)``
  (:func:`shbake.frames.band_matrices`).
  Two texel grids: ``box`` (OpenGL/KTX: texel centres at ``2(i + ½)/N - 1``, N equal texels)
  and ``edge`` (OpenEXR's cube-face envmap [4]: centres at ``2i/(N - 1) - 1``, on the face
  edges, each texel the part of the face nearest its centre, so edge texels are half and
  corner texels quarter texels).  :func:`texel_edges` gives both.
* angular map [2], ``θ = π r``: ``dω = π sin(π r)/r du dv``; nodes outside the disc have no
  weight, and pixels whose centre is outside it are ignored.

The integrand is smooth on a texel (Y_l varies on a scale of 1/l), so the rule converges
exponentially in q; :func:`nodes_per_texel` picks q from the texel size and l_max (fitted: the
table agrees with a 30-node rule to 1e-11).  ``tests/test_layouts.py`` checks the projection
against a dense reference that evaluates all six faces directly in another parametrization.
At the rim of an angular map the integrand has a kink, so there the rule converges slowly:
about 1e-5 of |L00| at n = 16 and 4e-7 at n = 64 (against a rule with twice the nodes).

References
----------
[1] R. Driscoll, "Cubemap texel solid angle" (2012): ∫∫ (1 + x² + y²)^(-3/2) dx dy
    = atan2(x y, √(1 + x² + y²)), the closed form used in ``conventions.cube_texel_solid_angles``.
[2] P. Debevec, Light Probe Image Gallery, angular map format.
[3] R. Green, Spherical Harmonic Lighting: The Gritty Details, GDC 2003 (the basis, §"SH
    projection" as a sum over texels weighted by their solid angle).
[4] OpenEXR, ``ImfEnvmap.cpp``: ``CubeMap::direction`` (pixel position / (N - 1) · 2 - 1).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from . import backend
from . import conventions as cv
from .basis import sh_eval
from .errors import UsageError
from .frames import mirror_signs, transform

#: Largest cached canonical-face table (bytes); bigger ones are recomputed per call.
CACHE_BYTES = 256 << 20
#: Float64 values per kernel launch (bounds memory: one array per coefficient).
_VALUES_PER_LAUNCH = 1 << 22


GRIDS = ("box", "edge")


def texel_edges(n: int, grid: str = "box") -> np.ndarray:
    """The n + 1 texel edges along one axis of a face (or an angular map) in [-1, 1]."""
    assert grid in GRIDS, grid
    if grid == "box" or n == 1:
        return np.linspace(-1.0, 1.0, n + 1)
    h = 2.0 / (n - 1)
    return np.concatenate([[-1.0], -1.0 + h * (np.arange(n - 1) + 0.5), [1.0]])


def nodes_per_texel(n: int, l_max: int) -> int:
    """q for an n×n face or angular map at l_max: ``ceil(2.5 + 0.9 (l_max + 8) h)``, h = 2/n the
    texel width, at most 32.  Fitted so that the canonical face's table agrees with a 30-node
    rule to 1e-11 for n = 1..256 and l_max = 2..16 (the integrand's nearest complex
    singularities shrink the rule's convergence radius as texels grow and as l grows)."""
    return min(32, math.ceil(2.5 + 0.9 * (l_max + 8) * (2.0 / n)))


def _face_point(a, b, w):
    """The canonical cube face (module docstring): plane point (sc, tc) → d = (sc, tc, 1)/ρ,
    dω = dsc dtc / ρ³."""
    import drjit as dr

    inv = dr.rsqrt(1.0 + a * a + b * b)
    return (a * inv, b * inv, inv), w * inv * inv * inv


def _disc_point(a, b, w):
    """The angular map [2]: (u, v) = (a, -b), θ = π r → d, dω = π sin(π r)/r du dv; no weight
    outside the disc."""
    import drjit as dr

    u, v = a, -b
    r = dr.sqrt(u * u + v * v)
    s, c = dr.sincos(math.pi * dr.minimum(r, 1.0))
    k = dr.select(r > 0, s / dr.maximum(r, 1e-300), math.pi)
    return (u * k, v * k, c), dr.select(r <= 1.0, w * (math.pi * k), 0.0)


@dataclasses.dataclass(frozen=True)
class Domain:
    """A square domain of texels that maps onto (part of) the sphere: its ``point`` (plane
    coordinates and node weights → unit directions and weights dω, traced in Dr.Jit), and
    whether its node weights are scaled to each texel's closed-form solid angle (the cube
    face) or its texels outside the unit disc are dropped (the angular map)."""

    name: str
    point: object
    exact_solid_angle: bool
    disc: bool


#: The canonical cube face and the angular map: the two domains of :func:`_integrate`.
CUBE_FACE = Domain("cube face", _face_point, exact_solid_angle=True, disc=False)
ANGULAR = Domain("angular map", _disc_point, exact_solid_angle=False, disc=True)


@backend.serialized
def _integrate(domain: Domain, n: int, l_max: int, q: int, row0: int, rows: int, cols: int,
               grid: str = "box") -> tuple:
    """(T, Σw): T (N, rows, cols) the basis integrated over the texels in rows row0.. and
    columns 0..cols-1 of the ``domain`` (the canonical cube face, or an angular map), and the
    node weights' sums (rows, cols).  One Dr.Jit Float64 kernel; the per-texel sums are block
    sums (no atomics: deterministic)."""
    t = backend.arrays()
    import drjit as dr

    xs, ws = np.polynomial.legendre.leggauss(q)
    xs, ws = (xs + 1.0) / 2.0, ws / 2.0  # on [0, 1]
    qq = q * q
    idx = dr.arange(t.UInt32, rows * cols * qq)
    node = idx % qq
    texel = idx // qq
    col = texel % dr.opaque(t.UInt32, cols)
    row = dr.opaque(t.UInt32, row0) + texel // dr.opaque(t.UInt32, cols)
    gx, gw = t.Float64(xs), t.Float64(ws)
    ka, kb = node % q, node // q
    e = texel_edges(n, grid)
    e0, de = t.Float64(e[:-1]), t.Float64(np.diff(e))
    wa, wb = dr.gather(t.Float64, de, col), dr.gather(t.Float64, de, row)
    a = dr.gather(t.Float64, e0, col) + dr.gather(t.Float64, gx, ka) * wa  # sc, or u
    b = dr.gather(t.Float64, e0, row) + dr.gather(t.Float64, gx, kb) * wb  # tc, or -v
    w = dr.gather(t.Float64, gw, ka) * dr.gather(t.Float64, gw, kb) * wa * wb
    (x, y, z), w = domain.point(a, b, w)
    ys = sh_eval(x, y, z, l_max)
    sums = [dr.block_sum(w * yk, qq, mode="evaluated") for yk in ys]
    wsum = dr.block_sum(w, qq, mode="evaluated")
    dr.eval(*sums, wsum)
    table = np.stack([np.asarray(v, dtype=np.float64) for v in sums]).reshape(-1, rows, cols)
    return table, np.asarray(wsum, dtype=np.float64).reshape(rows, cols)


def _table_rows(domain: Domain, n: int, l_max: int, grid: str = "box"):
    """Yield (row slice, T (N, rows, n)) blocks covering the whole n×n table.

    Only the top-left quadrant is integrated: mirroring a column (sc or u → -sc) is x → -x and
    mirroring a row is y → -y, both of which only flip the signs of some Y_k."""
    q = nodes_per_texel(n - 1 if grid == "edge" and n > 1 else n, l_max)  # widest texel
    half = (n + 1) // 2
    per = max(1, _VALUES_PER_LAUNCH // (cv.n_coeffs(l_max) * half * q * q))
    sx, sy = mirror_signs("x", l_max), mirror_signs("y", l_max)
    omega = cv.cube_texel_solid_angles(n, texel_edges(n, grid)) if domain.exact_solid_angle \
        else None
    if domain.disc:
        u, v = cv.angular_pixel_uv(n)
        outside = np.hypot(u[None, :], v[:, None]) > 1.0  # [row, column]
    for r0 in range(0, half, per):
        rows = min(per, half - r0)
        table, wsum = _integrate(domain, n, l_max, q, r0, rows, half, grid)
        if domain.exact_solid_angle:  # node weights scaled to each texel's closed-form Ω
            table *= (omega[r0:r0 + rows, :half] / wsum)[None]
        if domain.disc:
            table[:, outside[r0:r0 + rows, :half]] = 0.0
        right = table[:, :, :n - half][:, :, ::-1] * sx[:, None, None]  # columns n-1-i
        top = np.concatenate([table, right], axis=2)
        yield slice(r0, r0 + rows), top
        low = min(rows, n - half - r0)  # rows of this block with a mirror image below
        if low > 0:
            yield slice(n - r0 - low, n - r0), top[:, :low][:, ::-1] * sy[:, None, None]


@functools.lru_cache(maxsize=4)
def _cached_table(domain: Domain, n: int, l_max: int, grid: str) -> np.ndarray:
    out = np.empty((cv.n_coeffs(l_max), n, n))
    for rows, t in _table_rows(domain, n, l_max, grid):
        out[:, rows] = t
    return out


def _tables(domain: Domain, n: int, l_max: int, grid: str = "box"):
    """(row slice, T) blocks: from the cache when the table is small enough."""
    if cv.n_coeffs(l_max) * n * n * 8 <= CACHE_BYTES:
        yield slice(0, n), _cached_table(domain, n, l_max, grid)
    else:
        yield from _table_rows(domain, n, l_max, grid)


def angular_solid_angles(n: int) -> np.ndarray:
    """The solid angle of each pixel of an n×n angular map, (n, n) float64, as the projection
    integrates it: 2√π times its texel table's Y_00 row (0 for pixels whose centre is outside
    the circle)."""
    (_, table), = _tables(ANGULAR, n, 0)
    return 2.0 * math.sqrt(math.pi) * table[0]


def project_cube(faces: np.ndarray, l_max: int, grid: str = "box") -> np.ndarray:
    """Exact world-frame radiance coefficients of a cube map, texel by texel.

    Parameters
    ----------
    faces : array_like
        (6, n, n, 3) faces in the order +X, -X, +Y, -Y, +Z, -Z and the orientation of the
        OpenGL face table (:mod:`shbake.conventions`).
    l_max : int
        Highest band, in [0, 32].
    grid : {"box", "edge"}
        Where the texel centres lie (module docstring): OpenGL's box texels, or OpenEXR's
        texels centred on the face edges.

    Returns
    -------
    numpy.ndarray
        (N, 3) float64 radiance coefficients, N = (l_max+1)².

    Raises
    ------
    UsageError
        Wrongly shaped faces, an unknown grid, or l_max out of range.
    """
    l_max = cv.check_l_max(l_max, "project_cube()")
    f = np.asarray(faces)
    if f.ndim != 4 or f.shape[0] != 6 or f.shape[1] != f.shape[2] or f.shape[3] != 3:
        raise UsageError(f"project_cube(): faces must have shape (6, n, n, 3), got {f.shape}")
    if grid not in GRIDS:
        raise UsageError(f"project_cube(): grid must be one of {', '.join(GRIDS)}, got {grid!r}")
    n = f.shape[1]
    per_face = np.zeros((cv.n_coeffs(l_max), 6, 3))
    for rows, table in _tables(CUBE_FACE, n, l_max, grid):
        block = f[:, rows].reshape(6, -1, 3).astype(np.float64)
        per_face += np.tensordot(table.reshape(len(table), -1), block, axes=([1], [1]))  # BLAS
    out = np.zeros((cv.n_coeffs(l_max), 3))
    for face in range(6):  # face f is the canonical face moved by M_f: c += B(M_f) c_f
        out += transform(per_face[:, face], cv.cube_face_matrix(face))
    return out


def project_angular(image: np.ndarray, l_max: int) -> np.ndarray:
    """Exact world-frame radiance coefficients of an angular map (Debevec), pixel by pixel.

    Parameters
    ----------
    image : array_like
        (n, n, 3) angular map; pixels whose centre is outside the circle are ignored.
    l_max : int
        Highest band, in [0, 32].

    Returns
    -------
    numpy.ndarray
        (N, 3) float64 radiance coefficients.

    Raises
    ------
    UsageError
        A wrongly shaped image or l_max out of range.
    """
    l_max = cv.check_l_max(l_max, "project_angular()")
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[0] != img.shape[1] or img.shape[2] != 3:
        raise UsageError(f"project_angular(): image must have shape (n, n, 3), got {img.shape}")
    out = np.zeros((cv.n_coeffs(l_max), 3))
    for rows, table in _tables(ANGULAR, img.shape[0], l_max):
        block = img[rows].reshape(-1, 3).astype(np.float64)
        out += table.reshape(len(table), -1) @ block
    return out

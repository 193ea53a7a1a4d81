"""Every convention shbake uses, in one place.

This module is the only implementation of the mappings below; every other module imports them.

=====================  ==========================================================================
What                   Convention
=====================  ==========================================================================
Basis                  Real orthonormal spherical harmonics with the Condon–Shortley phase,
                       exactly the table of Green 2003 [2]:  ``Y_0^0 = ½√(1/π)``,
                       ``Y_1^-1 = -½√(3/π) y``, ``Y_1^0 = ½√(3/π) z``, ``Y_1^1 = -½√(3/π) x``, …
                       ``Y_l^m = √2 K_l^m cos(mφ) P_l^m(cos θ)`` (m > 0),
                       ``Y_l^0 = K_l^0 P_l^0(cos θ)``,
                       ``Y_l^m = √2 K_l^|m| sin(|m|φ) P_l^|m|(cos θ)`` (m < 0),
                       with ``P_l^m`` including the factor (-1)^m and
                       ``K_l^m = √((2l+1)/(4π) · (l-m)!/(l+m)!)``.  ∫ Y_k Y_k' dω = δ_kk'.
Basis axes             The basis is evaluated on *world-frame* unit vectors (x, y, z); its polar
                       axis is world +z (cos θ_SH = z, φ_SH = atan2(y, x)), as in Green's table
                       and ``drjit.sh_eval``.
Coefficient order      Flat index ``k = l(l+1) + m``, l = 0..l_max, m = -l..l;
                       ``N = (l_max+1)²`` coefficients; arrays are ``(N, 3)`` (RGB last).
World frame            Mitsuba 3's world frame, **y up** (``"mitsuba-world-y-up"``): the frame of a
                       Mitsuba ``envmap`` emitter whose ``to_world`` is the identity.
Lat-long image         Mitsuba's ``envmap`` (measured on Mitsuba 3.9.1, pinned by
                       ``tests/test_conventions.py`` against ``emitter.eval``): a W×H image,
                       row 0 at the top.
  column i             ``u = (i + ½) / W``  (texel centres; wraps: column W ≡ column 0)
  row j                ``v = j / (H - 1)``  (rows lie *on* the poles: row 0 at +y, row H-1 at -y)
  angles               ``φ = 2π u``, ``θ = π v``
  direction            ``d = (sin φ sin θ,  cos θ,  -cos φ sin θ)``
  inverse              ``u = atan2(x, -z) / 2π  (mod 1)``,  ``v = acos(y) / π``
  between texels       bilinear in (u, v): periodic in u, clamped in v.  The radiance function
                       of an image is *that* interpolant; shbake integrates it exactly.
  texel footprint      column i: u ∈ [i/W, (i+1)/W]; row j: v ∈ [(j-½)/(H-1), (j+½)/(H-1)] ∩ [0, 1]
                       (rows 0 and H-1 cover half a row at the poles).  A probe capture
                       averages radiance uniformly in solid angle over each footprint.
  size                 H >= 3 (``MIN_ROWS``): Mitsuba 3.9.1 maps 2-row images differently (as if
                       the rows sat at v = 0 and v = ½), so shbake refuses them.
Cube map               The OpenGL / KTX / glTF cube map [3]: faces in the order +X, -X, +Y, -Y,
                       +Z, -Z (files ``px nx py ny pz nz``), each N×N, row 0 at the top.
  texel (i, j)         ``s = (i + ½) / N``, ``t = (j + ½) / N``;  ``sc = 2s - 1``, ``tc = 2t - 1``
  face table           (OpenGL 4.6 §8.13, Table 8.19: the face is the major axis ``ma``)
                       ``+X: d ∝ ( 1, -tc, -sc)   -X: d ∝ (-1, -tc,  sc)``
                       ``+Y: d ∝ (sc,   1,  tc)   -Y: d ∝ (sc,  -1, -tc)``
                       ``+Z: d ∝ (sc, -tc,   1)   -Z: d ∝ (-sc, -tc, -1)``
                       i.e. ``sc = d[sc_axis]·sc_sign / |ma|`` etc. (``CUBE_TABLE``).  Seen from
                       inside, the faces are mirror images (the cube's frame is left-handed):
                       the convention, not a bug.  Other conventions: ``--mirror x|y|z``
                       (a reflection of every direction: cmgen's default output is ``x``, a
                       D3D left-handed cube used in this right-handed world is ``z``) and
                       ``--flip`` (every face stored bottom row first).
  texel radiance       constant over the texel (box); its solid angle in closed form,
                       ``Ω = F(a1,b1) - F(a0,b1) - F(a1,b0) + F(a0,b0)``,
                       ``F(a, b) = atan2(a b, √(1 + a² + b²))`` over (sc, tc) ∈ [a0,a1]×[b0,b1].
  crosses              N = W/4 (``hcross``, 4:3) or W/3 (``vcross``, 3:4); cells (column, row):
                       ::

                         hcross:        [+Y]                 vcross:      [+Y]
                                  [-X]  [+Z]  [+X]  [-Z]            [-X]  [+Z]  [+X]
                                        [-Y]                              [-Y]
                                                                          [-Z] rotated 180°

                       every other face upright, so neighbouring faces meet edge to edge.
  OpenEXR strip        OpenEXR's cube-face envmap (``envmap = cube``) [5]: N×6N, faces +X, -X, +Y,
                       -Y, +Z, -Z top to bottom.  Pixel (c, r) of a face is at
                       ``a = 2c/(N-1) - 1``, ``b = 2r/(N-1) - 1`` (centres *on* the face edges)
                       and ``+X: (1, -b, a)  -X: (-1, -b, -a)  +Y: (a, 1, -b)  -Y: (a, -1, b)
                       +Z: (-a, -b, 1)  -Z: (a, -b, -1)``: the OpenGL faces mirrored left-right
                       (±X, ±Z) or top-bottom (±Y), with edge-centred texels (each the part of
                       its face nearest its centre).  ``EXR_CUBE_TABLE`` below.
Angular map            Debevec's light-probe format [4]: an N×N image, the sphere in the
                       inscribed circle.  ``u = 2(i + ½)/N - 1``, ``v = 1 - 2(j + ½)/N``,
                       ``r = √(u² + v²)``, ``θ = π r`` from **+z** (the centre), so
                       ``d = (u/r · sin θ, v/r · sin θ, cos θ)``; inverse
                       ``(u, v) = (x, y) · acos(z) / (π √(x² + y²))``.  r = 1 is -z.  Pixels
                       whose centre is outside the circle are ignored; the radiance is constant
                       over each pixel's part of the disc; ``dω = π sin(π r) / r · du dv``.
Units                  ``radiance``: the map's values L (W m⁻² sr⁻¹ for a physical map; whatever the
                       file holds otherwise), coefficients ``L_lm = ∫ L Y_lm dω``.
                       ``irradiance``: ``E(n) = ∫ L(ω) max(0, n·ω) dω`` (W m⁻²), coefficients
                       ``E_lm = Â_l L_lm`` [1].  A diffuse surface of albedo ρ has outgoing
                       radiance ``ρ E / π``: "E/π" is the quantity some engines store.
=====================  ==========================================================================

The *native* frame of a lat-long image: the envmap's (θ, φ) are the polar and azimuthal angles
about world **+y**, not +z.  In the coordinates ``(a, b, c) = (-z, x, y)`` the envmap direction is
``(sin θ cos φ, sin θ sin φ, cos θ)``, so the SH basis of ``(a, b, c)`` separates into a function of
θ times a function of φ with exactly the envmap's angles.  ``NATIVE_FROM_WORLD`` is that linear map
(a reflection, det -1: the envmap's (θ, φ) run the other way round the axis).  The projection works
in this frame and converts per band (``project.native_to_world``).

References
----------
[1] R. Ramamoorthi, P. Hanrahan. An Efficient Representation for Irradiance Environment Maps.
    SIGGRAPH 2001.
[2] R. Green. Spherical Harmonic Lighting: The Gritty Details. GDC 2003.
[3] The OpenGL Graphics System, version 4.6 (Core Profile), §8.13 Cube Map Texture Selection,
    Table 8.19; the KTX 2.0 specification (cube faces +X, -X, +Y, -Y, +Z, -Z, origin top-left).
[4] P. Debevec. Light Probe Image Gallery, "angular map" format (www.pauldebevec.com/Probes).
[5] OpenEXR, ``ImfEnvmap.h`` / ``ImfEnvmap.cpp``: ``CubeMap::direction``, ``pixelPosition``.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from .errors import UsageError

BASIS = "real-orthonormal-condon-shortley"
ORDER = "l(l+1)+m"
FRAME = "mitsuba-world-y-up"
FORMAT = "shbake.sh/1"

#: The irradiance quantity's name (a coefficient set holds radiance unless it says so).
IRRADIANCE = "irradiance"

#: Fewest rows of a lat-long map (see the table above).
MIN_ROWS = 3

#: Largest l_max shbake accepts (float32 basis accuracy is tested up to here).
L_MAX_LIMIT = 32

#: (a, b, c) = NATIVE_FROM_WORLD @ (x, y, z) = (-z, x, y); see the module docstring.
NATIVE_FROM_WORLD = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


# ----------------------------------------------------------------------------------------------
# Coefficient indexing
# ----------------------------------------------------------------------------------------------
def sh_index(l: int, m: int) -> int:
    """Flat index k = l(l+1) + m of coefficient (l, m).

    Parameters
    ----------
    l, m : int
        Band and order.

    Returns
    -------
    int
        The flat index.

    Raises
    ------
    UsageError
        |m| > l.
    """
    if not -l <= m <= l:
        raise UsageError(f"sh_index(): m must be in [-{l}, {l}], got {m}")
    return l * (l + 1) + m


def sh_lm(k: int) -> tuple[int, int]:
    """Inverse of :func:`sh_index`: (l, m) of flat index k.

    Parameters
    ----------
    k : int
        A flat index >= 0.

    Returns
    -------
    tuple of int
        (l, m).

    Raises
    ------
    None
        Pure arithmetic.
    """
    l = math.isqrt(k)
    return l, k - l * (l + 1)


def n_coeffs(l_max: int) -> int:
    """Number of coefficients (l_max + 1)² of a band-limited set.

    Parameters
    ----------
    l_max : int
        Highest band.

    Returns
    -------
    int
        (l_max + 1)².

    Raises
    ------
    None
        Pure arithmetic.
    """
    return (l_max + 1) ** 2


def band_of_index(l_max: int) -> np.ndarray:
    """l of every flat index k < (l_max+1)², as an int array."""
    return np.repeat(np.arange(l_max + 1), 2 * np.arange(l_max + 1) + 1)


def per_index(weights) -> np.ndarray:
    """Per-band values w_l (l = 0..L) spread to every flat index k < (L+1)²: w_l repeated
    2l + 1 times, as a band window or Â_l scales a coefficient set."""
    weights = np.asarray(weights)
    return weights[band_of_index(len(weights) - 1)]


def check_l_max(l_max, where: str = "bake()") -> int:
    """Validate l_max at an API boundary; the message echoes the input and the allowed range."""
    if isinstance(l_max, bool) or not isinstance(l_max, (int, np.integer)):
        raise UsageError(f"{where}: l_max must be an integer in [0, {L_MAX_LIMIT}], got {l_max!r}")
    if not 0 <= l_max <= L_MAX_LIMIT:
        raise UsageError(f"{where}: l_max must be in [0, {L_MAX_LIMIT}], got {l_max}")
    return int(l_max)


# ----------------------------------------------------------------------------------------------
# Lat-long mapping (Mitsuba's envmap).  The functions take numpy arrays or Dr.Jit arrays.
# ----------------------------------------------------------------------------------------------
def _xp(x):
    """The math functions that fit x: Dr.Jit's for Dr.Jit arrays, numpy's otherwise."""
    if type(x).__module__.startswith("drjit"):
        import drjit as dr

        return SimpleNamespace(sin=dr.sin, cos=dr.cos, atan2=dr.atan2, acos=dr.safe_acos,
                               floor=dr.floor, sincos=dr.sincos)
    return SimpleNamespace(sin=np.sin, cos=np.cos, atan2=np.arctan2,
                           acos=lambda t: np.arccos(np.clip(t, -1.0, 1.0)), floor=np.floor,
                           sincos=lambda t: (np.sin(t), np.cos(t)))


def texel_uv(i, j, width: int, height: int):
    """(u, v) of the centre of column i, row j of a width×height lat-long image."""
    if height < 2:
        raise UsageError(f"texel_uv(): a lat-long map needs at least 2 rows, got {height}")
    return (i + 0.5) / width, j / (height - 1)


def uv_to_angles(u, v):
    """(θ, φ) = (π v, 2π u)."""
    return math.pi * v, 2.0 * math.pi * u


def angles_to_dir(theta, phi):
    """World direction (x, y, z) = (sin φ sin θ, cos θ, -cos φ sin θ)."""
    xp = _xp(theta)
    st, ct = xp.sincos(theta)
    sp, cp = xp.sincos(phi)
    return sp * st, ct, -cp * st


def uv_to_dir(u, v):
    """World direction of lat-long coordinates (u, v): ``(sin φ sin θ, cos θ, -cos φ sin θ)``.

    Parameters
    ----------
    u, v : numpy.ndarray or Dr.Jit array
        Lat-long coordinates (φ = 2πu, θ = πv).

    Returns
    -------
    tuple
        (x, y, z), arrays of the input's type.

    Raises
    ------
    None
        Pure arithmetic.
    """
    return angles_to_dir(*uv_to_angles(u, v))


def dir_to_uv(x, y, z):
    """Lat-long (u, v) in [0, 1)×[0, 1] of unit world directions (Mitsuba's envmap mapping).

    Parameters
    ----------
    x, y, z : numpy.ndarray or Dr.Jit array
        Components of unit vectors.

    Returns
    -------
    tuple
        (u, v), arrays of the input's type.

    Raises
    ------
    None
        Pure arithmetic: non-unit vectors give the (u, v) of their direction.
    """
    xp = _xp(x)
    u = xp.atan2(x, -z) * (0.5 / math.pi)
    u = u - xp.floor(u)
    v = xp.acos(y) * (1.0 / math.pi)
    return u, v


def uv_to_pixel(u, v, width: int, height: int):
    """Continuous pixel coordinates (column, row) of (u, v): integers at texel centres."""
    return u * width - 0.5, v * (height - 1)


def sample_footprint(i, j, width: int, height: int, xi_u, xi_v):
    """Direction uniform in solid angle over the footprint of texel (i, j), from (ξu, ξv) in
    [0, 1)² (numpy or Dr.Jit arrays): φ uniform over the column, cos θ uniform over the row."""
    xp = _xp(xi_u)
    dv = 1.0 / (height - 1)
    v0 = j * dv - 0.5 * dv
    v1 = v0 + dv
    if type(v0).__module__.startswith("drjit"):
        import drjit as dr

        v0, v1 = dr.maximum(v0, 0.0), dr.minimum(v1, 1.0)
    else:
        v0, v1 = np.maximum(v0, 0.0), np.minimum(v1, 1.0)
    z0, z1 = xp.cos(math.pi * v0), xp.cos(math.pi * v1)
    z = z0 + (z1 - z0) * xi_v
    theta = xp.acos(z)
    phi = (i + xi_u) * (2.0 * math.pi / width)
    return angles_to_dir(theta, phi)


def latlong_directions(width: int, height: int) -> np.ndarray:
    """The world direction of every texel centre of a width×height lat-long map.

    Parameters
    ----------
    width, height : int
        The map's size (height >= 2).

    Returns
    -------
    numpy.ndarray
        (height, width, 3) float64 unit vectors.

    Raises
    ------
    UsageError
        Fewer than 2 rows.
    """
    i, j = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    u, v = texel_uv(i, j, width, height)
    return np.stack(uv_to_dir(u, v), axis=-1)


def latlong_lookup(image: np.ndarray, x, y, z) -> np.ndarray:
    """The radiance function of a lat-long image at unit directions (numpy, float64 result).

    Bilinear in (u, v), periodic in u, clamped in v: the interpolant Mitsuba's envmap evaluates.
    Used as the reference radiance function (tests, resampling), not in the projection itself.
    """
    img = np.asarray(image)
    h, w = img.shape[:2]
    u, v = dir_to_uv(np.asarray(x, np.float64), np.asarray(y, np.float64),
                     np.asarray(z, np.float64))
    col, row = uv_to_pixel(u, v, w, h)
    c0 = np.floor(col)
    fu = (col - c0)[..., None]
    c0 = c0.astype(np.int64) % w
    c1 = (c0 + 1) % w
    row = np.clip(row, 0.0, h - 1)
    r0 = np.clip(np.floor(row), 0, h - 2).astype(np.int64)
    fv = (row - r0)[..., None]
    r1 = r0 + 1
    img = img.astype(np.float64)
    return ((1 - fv) * ((1 - fu) * img[r0, c0] + fu * img[r0, c1])
            + fv * ((1 - fu) * img[r1, c0] + fu * img[r1, c1]))


# ----------------------------------------------------------------------------------------------
# Cube maps (OpenGL / KTX / glTF) and angular maps (Debevec).  numpy in, numpy out.
# ----------------------------------------------------------------------------------------------
CUBE_FACES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")
CUBE_FILES = ("px", "nx", "py", "ny", "pz", "nz")
#: Per face: (major axis, its sign, (sc axis, sign), (tc axis, sign)): OpenGL 4.6 Table 8.19.
CUBE_TABLE = (
    (0, +1, (2, -1), (1, -1)),
    (0, -1, (2, +1), (1, -1)),
    (1, +1, (0, +1), (2, +1)),
    (1, -1, (0, +1), (2, -1)),
    (2, +1, (0, +1), (1, -1)),
    (2, -1, (0, -1), (1, -1)),
)
#: OpenEXR's cube-face envmap, per face: the axis (1: columns, 0: rows) that mirrors the face
#: as stored into the OpenGL orientation of ``CUBE_TABLE`` (see the table above).
EXR_CUBE_FLIPS = (1, 1, 0, 0, 1, 1)
#: Cross layouts: size in faces (columns, rows), and per face (column, row, rotated 180°).
CROSSES = {
    "hcross": ((4, 3), ((2, 1, False), (0, 1, False), (1, 0, False), (1, 2, False),
                        (1, 1, False), (3, 1, False))),
    "vcross": ((3, 4), ((2, 1, False), (0, 1, False), (1, 0, False), (1, 2, False),
                        (1, 1, False), (1, 3, True))),
}


def cube_face_matrix(face: int) -> np.ndarray:
    """M_f with ``d ∝ M_f (sc, tc, 1)`` on face f: a signed permutation (see the table)."""
    major, sign, (sa, ss), (ta, ts) = CUBE_TABLE[face]
    m = np.zeros((3, 3))
    m[sa, 0], m[ta, 1], m[major, 2] = ss, ts, sign
    return m


def cube_texel_centres(n: int) -> np.ndarray:
    """(sc, tc) of the texel centres of an n×n face: (n,) values 2(i + ½)/n - 1 (same for rows)."""
    return (2.0 * np.arange(n) + 1.0) / n - 1.0


def cube_to_dir(face, sc, tc):
    """Unit world directions (..., 3) of face coordinates (sc, tc) ∈ [-1, 1]² on ``face``."""
    face = np.asarray(face)
    sc, tc = np.broadcast_arrays(np.asarray(sc, np.float64), np.asarray(tc, np.float64))
    face = np.broadcast_to(face, sc.shape)
    mats = np.stack([cube_face_matrix(f) for f in range(6)])[face]  # (..., 3, 3)
    d = np.einsum("...ij,...j->...i", mats, np.stack([sc, tc, np.ones_like(sc)], -1))
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def dir_to_cube(x, y, z):
    """(face, sc, tc) of unit directions: the face is the major axis (ties go to x, then y)."""
    r = np.stack(np.broadcast_arrays(*(np.asarray(c, np.float64) for c in (x, y, z))), -1)
    a = np.abs(r)
    major = np.where((a[..., 0] >= a[..., 1]) & (a[..., 0] >= a[..., 2]), 0,
                     np.where(a[..., 1] >= a[..., 2], 1, 2))
    ma = np.take_along_axis(r, major[..., None], -1)[..., 0]
    face = 2 * major + (ma < 0)
    table = np.array([[t[2][0], t[2][1], t[3][0], t[3][1]] for t in CUBE_TABLE])[face]
    sc = np.take_along_axis(r, table[..., 0:1], -1)[..., 0] * table[..., 1] / np.abs(ma)
    tc = np.take_along_axis(r, table[..., 2:3], -1)[..., 0] * table[..., 3] / np.abs(ma)
    return face, sc, tc


def cube_texel_solid_angles(n: int, edges=None) -> np.ndarray:
    """(n, n) solid angles of an n×n face's texels, in closed form (the table's F); ``edges``
    (n + 1 values in [-1, 1]) are the texel edges, evenly spaced by default."""
    e = np.linspace(-1.0, 1.0, n + 1) if edges is None else np.asarray(edges, np.float64)
    a, b = np.meshgrid(e, e)  # [row, column]: b = tc along rows, a = sc along columns
    f = np.arctan2(a * b, np.sqrt(1.0 + a * a + b * b))
    return f[1:, 1:] - f[1:, :-1] - f[:-1, 1:] + f[:-1, :-1]


def angular_to_dir(u, v):
    """Unit directions (..., 3) of angular-map coordinates (u, v), r = √(u² + v²) <= 1."""
    u, v = np.broadcast_arrays(np.asarray(u, np.float64), np.asarray(v, np.float64))
    r = np.hypot(u, v)
    theta = math.pi * np.minimum(r, 1.0)
    k = np.where(r > 0, np.sin(theta) / np.where(r > 0, r, 1.0), math.pi)
    return np.stack([u * k, v * k, np.cos(theta)], -1)


def dir_to_angular(x, y, z):
    """Angular-map (u, v) of unit directions: (x, y) · acos(z) / (π √(x² + y²))."""
    x, y, z = np.broadcast_arrays(*(np.asarray(c, np.float64) for c in (x, y, z)))
    rho = np.hypot(x, y)
    k = np.where(rho > 0, np.arccos(np.clip(z, -1.0, 1.0)) / (math.pi * np.where(rho > 0, rho, 1.0)),
                 0.0)
    return x * k, y * k


def angular_pixel_uv(n: int) -> tuple:
    """(u, v), each (n,), of the pixel centres of an n×n angular map: u by column, v by row."""
    c = (2.0 * np.arange(n) + 1.0) / n - 1.0
    return c, -c

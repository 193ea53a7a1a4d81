"""Exact SH projection of a lat-long map: C_lm = ∫ L(ω) Y_lm(ω) dω.

``L`` is the radiance function Mitsuba's ``envmap`` defines for the image: bilinear in (u, v)
between texel centres (:mod:`shbake.conventions`).  Written as a sum of texel values times
separable "hat" functions, ``L(θ, φ) = Σ_ij T_ij h_j(θ) g_i(φ)``, where ``g_i`` is the periodic
tent of half-width Δφ = 2π/W centred on column i and ``h_j`` the tent of half-width
Δθ = π/(H-1) centred on row j (cut at the poles).  In the image's native frame
(:data:`~shbake.conventions.NATIVE_FROM_WORLD`) the basis separates too,
``Z_lm(θ, φ) = K_l^|m| P_l^|m|(cos θ) · {√2 cos mφ, 1, √2 sin |m|φ}``, so

    C'_lm = Σ_j A_l|m|(j) · Φ_|m| · Σ_i T_ij {cos, 1, sin}(|m| φ_i)

with

* the φ integral in closed form: ∫ g_i(φ) e^{imφ} dφ = Δφ · sinc²(mΔφ/2) · e^{imφ_i}
  (the Fourier transform of a triangle), so ``Φ_m = √2 Δφ sinc²(mΔφ/2)`` (Φ_0 = Δφ);
* the θ integral ``A_lm(j) = ∫ h_j(θ) K P_l^m(cos θ) sin θ dθ`` by Gauss–Legendre on each
  cell between two rows, with enough nodes to be exact to float64 rounding (the integrand is a
  trigonometric polynomial of degree l+1 times a linear function);
* the inner sums over columns (the only pass over all pixels) as one Dr.Jit kernel: a symbolic
  loop per (row, every 16th column) that accumulates in registers, with no atomics, so results
  are deterministic; the 16 partial sums of a row are added by a fixed block sum.

Finally each band is taken from the native to the world basis by an exact orthogonal matrix
(:func:`native_to_world`, :mod:`shbake.frames`).

References
----------
[1] R. Green. Spherical Harmonic Lighting: The Gritty Details. GDC 2003 (the basis).
[2] R. Ramamoorthi, P. Hanrahan. An Efficient Representation for Irradiance Environment Maps.
    SIGGRAPH 2001, eq. (6): L_lm = ∫ L(θ, φ) Y_lm(θ, φ) sin θ dθ dφ.
[3] G. H. Golub, J. H. Welsch. Calculation of Gauss Quadrature Rules. Math. Comp. 23, 1969.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from . import backend
from .basis import legendre_q
from .color import LUMA
from .conventions import MIN_ROWS, NATIVE_FROM_WORLD, check_l_max, n_coeffs, sh_index
from .errors import UsageError
from .frames import apply, band_matrices

#: Threads per row in the column-sum kernel: thread k of a row takes columns k, k + 16, k + 32,
#: ..., so the 16 SIMD lanes of one vector (AVX-512; 8 with AVX2) read 16 adjacent pixels, a
#: few cache lines, instead of 16 rows apart.  Measured against contiguous column ranges per
#: thread: 1.7x faster at l_high 20 on 4096x2048 (32 and 64 threads per row were slower).
_INTERLEAVE = 16
#: Pixels per launch: maps above this go in row blocks (bounded working set for huge maps).
#: Up to 4096×4096 is one launch: each launch re-records the loop, and with 1 << 20 a 4096×2048
#: map took 8 launches and ~40 % longer; smaller blocks did not lower the peak memory (measured).
_PIXELS_PER_LAUNCH = 1 << 24


def _sinc(x: np.ndarray) -> np.ndarray:
    return np.sinc(x / np.pi)  # numpy's sinc is sin(πx)/(πx)


@functools.lru_cache(maxsize=16)
def phi_factors(width: int, l_max: int) -> np.ndarray:
    """Φ_m for m = 0..l_max: the closed-form φ integral of a column tent (module docstring)."""
    dphi = 2.0 * math.pi / width
    m = np.arange(l_max + 1, dtype=np.float64)
    f = dphi * _sinc(m * dphi / 2.0) ** 2
    f[1:] *= math.sqrt(2.0)
    return f


def gl_nodes_per_cell(height: int, l_max: int) -> int:
    """Gauss–Legendre nodes per row cell: exact to float64 rounding (tested at twice as many)."""
    dtheta = math.pi / (height - 1)
    return int(min(48, 6 + math.ceil((l_max + 2) * dtheta)))


@functools.lru_cache(maxsize=16)
def theta_weights(height: int, l_max: int, nodes: int | None = None) -> np.ndarray:
    """A[j, (l, m)]: ∫ h_j(θ) K_l^m P_l^m(cos θ) sin θ dθ, for m >= 0, as (H, n_lm) float64.

    The (l, m) column order is that of :func:`lm_pairs`.
    """
    n = nodes or gl_nodes_per_cell(height, l_max)
    t, w = np.polynomial.legendre.leggauss(n)
    t, w = 0.5 * (t + 1.0), 0.5 * w  # on [0, 1]
    dtheta = math.pi / (height - 1)
    theta = (np.arange(height - 1)[:, None] + t[None, :]) * dtheta  # (cells, n)
    z, s = np.cos(theta), np.sin(theta)
    q = legendre_q(z, l_max)
    pairs = lm_pairs(l_max)
    w_top, w_bottom = w * (1.0 - t) * dtheta, w * t * dtheta  # weights of rows j and j+1
    a = np.zeros((height, len(pairs)))
    s_m = s.copy()  # sin^(m+1) θ: the Legendre factor sin^m and the area element sin θ
    for m in range(l_max + 1):
        for l in range(m, l_max + 1):  # one (cells, n) array at a time: memory stays small
            f = q[l, m] * s_m
            col = pairs.index((l, m))
            a[:-1, col] += f @ w_top
            a[1:, col] += f @ w_bottom
        s_m = s_m * s
    return a


@functools.lru_cache(maxsize=None)
def lm_pairs(l_max: int) -> tuple:
    """(l, m) with 0 <= m <= l <= l_max, the column order of :func:`theta_weights`."""
    return tuple((l, m) for l in range(l_max + 1) for m in range(l + 1))


def column_sums(image: np.ndarray, l_max: int, luminance_above: int | None = None) -> tuple:
    """Row blocks of :func:`_column_sums` (fixed partition: deterministic, bounded memory):
    (S as (2·l_max+1, 3, H), the number of negative pixel values)."""
    h, w, _ = image.shape
    rows = max(1, _PIXELS_PER_LAUNCH // w)
    parts = [_column_sums(image[r:r + rows], l_max, luminance_above) for r in range(0, h, rows)]
    return np.concatenate([p[0] for p in parts], axis=-1), sum(p[1] for p in parts)


def _column_sums(image: np.ndarray, l_max: int, luminance_above: int | None = None) -> tuple:
    """S[m + l_max, c, j] = Σ_i T[j, i, c] · {sin |m|φ_i (m<0), 1 (m=0), cos mφ_i (m>0)}, and
    the number of values T < 0 (counted in the same pass: bake's negative-pixel policy needs it,
    and a second pass over a 4096×2048 map cost about a third of the projection).

    With ``luminance_above`` = c < l_max, the slots |m| > c sum the texels' Rec.709 luminance
    instead (:data:`shbake.color.LUMA`, in every channel): one running sum where three were, for
    callers that read those frequencies only through their luminance (bake's truncation figure).

    One Dr.Jit kernel over all pixels: :data:`_INTERLEAVE` threads per row, each a symbolic
    loop over every 16th column with float32 products and running sums (W/16 terms), its
    cos/sin(mφ) by the angle-addition recurrence from cos/sin φ.  The same kernel packs the
    3(2·l_max+1) sums of every thread into one buffer (``dr.ravel``); a block sum adds the 16
    partial sums of each row (fixed blocks: deterministic, no atomics); numpy gets one array.
    ``image``: (H, W, 3) float32, C-contiguous (mapped, not copied).
    """
    t = backend.arrays()
    import drjit as dr

    h, w, _ = image.shape
    chunks = min(_INTERLEAVE, w)
    pixels = t.Float(image.reshape(-1))
    threads = h * chunks
    tid = dr.arange(t.UInt32, threads)
    n_chunks, width = dr.opaque(t.UInt32, chunks), dr.opaque(t.UInt32, w)
    row = tid // n_chunks
    col = tid - row * n_chunks
    dphi = 2.0 * math.pi / w
    n_m = 2 * l_max + 1
    color = l_max if luminance_above is None else min(max(luminance_above, 0), l_max)
    # running sums: 3 channels per slot |m| <= color ([m + color][c]), then luminance per slot
    # above it (cos, sin of each m)
    acc = [t.Float(0.0) for _ in range(3 * (2 * color + 1) + 2 * (l_max - color))]
    luma = [float(v) for v in LUMA]
    # cos/sin φ of the thread's column, stepped by the exact rotation through chunks·Δφ in
    # float64 (drift ~1e-16 a step; one float32 sincos per pixel cost 10-20 % more)
    s0, c0 = dr.sincos((t.Float64(col) + 0.5) * dr.opaque(t.Float64, dphi))
    c_step = dr.opaque(t.Float64, math.cos(chunks * dphi))
    s_step = dr.opaque(t.Float64, math.sin(chunks * dphi))

    def cond(col, neg, c64, s64, *acc):
        return col < width

    def body(col, neg, c64, s64, *acc):
        acc = list(acc)
        c1, s1 = t.Float(c64), t.Float(s64)
        base = (row * width + col) * 3
        rgb = [dr.gather(t.Float, pixels, base + c) for c in range(3)]
        for c in range(3):
            neg = dr.select(rgb[c] < 0, neg + 1, neg)
        if color < l_max:
            lum = dr.fma(rgb[0], luma[0], dr.fma(rgb[1], luma[1], rgb[2] * luma[2]))
        cm, sm = t.Float(1.0), t.Float(0.0)
        for m in range(l_max + 1):
            if m:
                cm, sm = cm * c1 - sm * s1, sm * c1 + cm * s1
            if m > color:
                k = 3 * (2 * color + 1) + 2 * (m - color - 1)
                acc[k], acc[k + 1] = dr.fma(lum, cm, acc[k]), dr.fma(lum, sm, acc[k + 1])
                continue
            for c in range(3):
                k = (color + m) * 3 + c
                acc[k] = dr.fma(rgb[c], cm, acc[k])
                if m:
                    k = (color - m) * 3 + c
                    acc[k] = dr.fma(rgb[c], sm, acc[k])
        c64, s64 = c64 * c_step - s64 * s_step, s64 * c_step + c64 * s_step
        return (col + n_chunks, neg, c64, s64, *acc)

    out = dr.while_loop((col, t.UInt32(0), c0, s0, *acc), cond, body)
    neg, sums = out[1], out[4:]
    # packed [k][thread] by the loop's own kernel: ravel is one scatter of all the sums (separate
    # scatters into one buffer ran as one kernel each, and after the loop, 51 more launches)
    packed = dr.ravel(t.module.ArrayXf(sums), order="C")
    dr.eval(neg, packed)
    rows = np.asarray(dr.block_sum(packed, chunks, mode="evaluated"), np.float64)  # [k][row]
    negatives = int(np.asarray(neg, dtype=np.int64).sum())  # int64: no overflow at any size
    s = np.empty((n_m, 3, h))
    s[l_max - color: l_max + color + 1] = rows[: 3 * (2 * color + 1) * h].reshape(-1, 3, h)
    grey = rows[3 * (2 * color + 1) * h:].reshape(l_max - color, 2, 1, h)  # [m - color - 1][cos, sin]
    s[l_max + color + 1:] = grey[:, 0]
    s[: l_max - color] = grey[::-1, 1]  # slot m + l_max for m = -l_max .. -color - 1
    return s, negatives


@functools.lru_cache(maxsize=16)
def slot_weights(height: int, width: int, l_max: int) -> tuple:
    """For each φ slot m + l_max of :func:`column_sums` (m in [-l_max, l_max]): the coefficient
    indices it feeds and their row weights A_l|m|(j) · Φ_|m|, (H, count) float64, read-only."""
    a, phi = theta_weights(height, l_max), phi_factors(width, l_max)
    out = []
    for m in range(-l_max, l_max + 1):
        cols = [(col, l) for col, (l, mm) in enumerate(lm_pairs(l_max)) if mm == abs(m)]
        weights = np.ascontiguousarray(a[:, [col for col, _ in cols]] * phi[abs(m)])
        weights.setflags(write=False)
        out.append((np.array([sh_index(l, m) for _, l in cols]), weights))
    return tuple(out)


def project_native(images: np.ndarray, l_max: int, negatives: list | None = None,
                   luminance_above: int | None = None) -> np.ndarray:
    """Coefficients (K, N, 3) float64 of K images (K, H, W, 3) in their native frame.

    Rows are independent in :func:`column_sums`, so K maps are one (K·H)-row kernel launch.
    ``negatives``, a list, receives the number of negative pixel values the kernel counted.
    """
    k, h, w, _ = images.shape
    s, neg = column_sums(images.reshape(k * h, w, 3), l_max, luminance_above)
    s = s.reshape(2 * l_max + 1, 3, k, h)  # (slot, channel, map, row)
    if negatives is not None:
        negatives.append(neg)
    out = np.zeros((n_coeffs(l_max), k, 3))
    for slot, (index, weights) in enumerate(slot_weights(h, w, l_max)):  # C = Σ_j A Φ S (eq. above)
        out[index] = (s[slot] @ weights).transpose(2, 1, 0)
    return out.transpose(1, 0, 2)


def native_to_world(coeffs: np.ndarray, l_max: int) -> np.ndarray:
    """World-frame coefficients (K, N, 3) from native-frame ones.

    The native basis is Z_lm(d) = Y_lm(Q d) with Q = NATIVE_FROM_WORLD, so the native
    coefficients are c' = B(Q) c (:mod:`shbake.frames`) and c = B(Qᵀ) c' per band.
    """
    with np.errstate(invalid="ignore", over="ignore"):  # NaN pixels: bake() names them
        return np.matmul(_world_from_native(l_max), coeffs)


@functools.lru_cache(maxsize=None)
def _world_from_native(l_max: int) -> np.ndarray:
    """The blocks of :func:`native_to_world` as one block-diagonal (N, N) matrix (one matmul
    instead of a loop over bands), read-only."""
    eye = np.eye(n_coeffs(l_max))
    m = apply(band_matrices(NATIVE_FROM_WORLD.T, l_max), eye)
    m.setflags(write=False)
    return m


@backend.serialized
def project_latlong(image: np.ndarray, l_max: int, negatives: list | None = None,
                    luminance_above: int | None = None) -> np.ndarray:
    """Exact world-frame radiance coefficients of lat-long maps (module docstring).

    Parameters
    ----------
    image : array_like
        (H, W, 3) float32 in Mitsuba's envmap mapping, or (K, H, W, 3): K maps of one size,
        projected in one kernel.
    l_max : int
        Highest band, in [0, 32].
    negatives : list, optional
        Receives the number of negative pixel values (counted by the projection's own pass
        over the pixels, so a caller needs no second one).
    luminance_above : int, optional
        The caller reads bands above this one only through their Rec.709 luminance
        (:func:`shbake.color.luminance_coeffs`), as bake's truncation figure does: their
        coefficients then have the right luminance but not the right colour (the frequencies
        |m| above it are summed once, in luminance, where three sums were: ~35 % of the
        projection at l_max 8 above 2).

    Returns
    -------
    numpy.ndarray
        (N, 3) float64 coefficients, N = (l_max+1)², or (K, N, 3).

    Raises
    ------
    UsageError
        A wrongly shaped image (fewer than 3 rows included) or l_max out of range.
    """
    l_max = check_l_max(l_max, "project_latlong()")
    img = np.ascontiguousarray(image, dtype=np.float32)
    if img.ndim not in (3, 4) or img.shape[-1] != 3:
        raise UsageError(f"project_latlong(): image must have shape (H, W, 3) or (K, H, W, 3), "
                         f"got {np.shape(image)}")
    if img.shape[-3] < MIN_ROWS:
        raise UsageError(f"project_latlong(): a lat-long map needs at least {MIN_ROWS} rows, "
                         f"got {img.shape[-3]}")
    maps = img.reshape((-1,) + img.shape[-3:])
    native = project_native(maps, l_max, negatives, luminance_above)
    if not np.isfinite(native).all() and np.isfinite(maps).all():
        # finite pixels near float32's maximum overflow the float32 running sums: project the
        # map scaled by an exact power of two (peak → 2^64) and scale the float64 result back
        # (only texels below peak·2^-190 lose precision; they are far below its rounding)
        exp = math.frexp(float(np.abs(maps).max()))[1]
        native = project_native(np.ldexp(maps, 64 - exp).astype(np.float32), l_max,
                                luminance_above=luminance_above)
        native = np.ldexp(native, exp - 64)
    out = native_to_world(native, l_max)
    return out[0] if img.ndim == 3 else out


def project_latlong_reference(image: np.ndarray, l_max: int) -> np.ndarray:
    """The same exact projection written straightforwardly in numpy float64 (no Dr.Jit).

    Per-texel weights ``A(j)·Φ_m·trig(mφ_i)`` for every coefficient, summed over all texels in
    float64.  The reference for float32-accumulation tests and the baseline of ``bench/``.
    """
    h, w, _ = image.shape
    a, phi = theta_weights(h, l_max), phi_factors(w, l_max)
    ph = 2.0 * math.pi * (np.arange(w) + 0.5) / w
    x = np.asarray(image, dtype=np.float64)
    out = np.zeros((1, n_coeffs(l_max), 3))
    for col, (l, m) in enumerate(lm_pairs(l_max)):
        for sign, trig in ((1, np.cos), (-1, np.sin)):
            if m == 0 and sign < 0:
                continue
            weight = a[:, col, None] * (phi[m] * trig(m * ph))[None, :]
            out[0, sh_index(l, sign * m)] = np.einsum("ji,jic->c", weight, x)
    return native_to_world(out, l_max)[0]

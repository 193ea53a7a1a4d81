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
  loop per (row, chunk of columns) that accumulates in registers, with no atomics, so results
  are deterministic; partial sums are added in float64.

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
from .conventions import MIN_ROWS, NATIVE_FROM_WORLD, check_l_max, n_coeffs, sh_index
from .errors import UsageError
from .frames import apply, band_matrices

#: Threads the column-sum kernel aims for (rows × column chunks).
_TARGET_THREADS = 8192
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


def column_sums(image: np.ndarray, l_max: int) -> tuple:
    """Row blocks of :func:`_column_sums` (fixed partition: deterministic, bounded memory):
    (S, the number of negative pixel values)."""
    h, w, _ = image.shape
    rows = max(1, _PIXELS_PER_LAUNCH // w)
    parts = [_column_sums(image[r:r + rows], l_max) for r in range(0, h, rows)]
    return np.concatenate([p[0] for p in parts]), sum(p[1] for p in parts)


def _column_sums(image: np.ndarray, l_max: int) -> tuple:
    """S[j, m + l_max, c] = Σ_i T[j, i, c] · {sin |m|φ_i (m<0), 1 (m=0), cos mφ_i (m>0)}, and
    the number of values T < 0 (counted in the same pass: bake's negative-pixel policy needs it,
    and a second pass over a 4096×2048 map cost about a third of the projection).

    One Dr.Jit kernel over all pixels (float32 products, float32 running sums over at most
    ``ceil(W / chunks)`` columns, float64 sums of the chunks).  ``image``: (H, W, 3) float32,
    C-contiguous.
    """
    t = backend.arrays()
    import drjit as dr

    h, w, _ = image.shape
    chunks = max(1, min(w, -(-_TARGET_THREADS // h)))
    per = -(-w // chunks)
    pixels = t.Float(image.reshape(-1))

    tid = dr.arange(t.UInt32, h * chunks)
    n_chunks, width = dr.opaque(t.UInt32, chunks), dr.opaque(t.UInt32, w)
    row = tid // n_chunks
    col = (tid - row * n_chunks) * dr.opaque(t.UInt32, per)
    end = dr.minimum(col + dr.opaque(t.UInt32, per), width)
    dphi = dr.opaque(t.Float, 2.0 * math.pi / w)
    n_m = 2 * l_max + 1
    acc = [t.Float(0.0) for _ in range(3 * n_m)]

    def cond(col, neg, *acc):
        return col < end

    def body(col, neg, *acc):
        acc = list(acc)
        s1, c1 = dr.sincos((t.Float(col) + 0.5) * dphi)
        base = (row * width + col) * 3
        rgb = [dr.gather(t.Float, pixels, base + c) for c in range(3)]
        for c in range(3):
            neg = dr.select(rgb[c] < 0, neg + 1, neg)
        cm, sm = t.Float(1.0), t.Float(0.0)
        for m in range(l_max + 1):
            if m:
                cm, sm = cm * c1 - sm * s1, sm * c1 + cm * s1
            for c in range(3):
                k = (l_max + m) * 3 + c
                acc[k] = dr.fma(rgb[c], cm, acc[k])
                if m:
                    k = (l_max - m) * 3 + c
                    acc[k] = dr.fma(rgb[c], sm, acc[k])
        return (col + 1, neg, *acc)

    out = dr.while_loop((col, t.UInt32(0), *acc), cond, body)
    neg, sums = out[1], out[2:]
    dr.eval(neg, *sums)
    part = np.stack([np.asarray(s, dtype=np.float64) for s in sums], axis=-1)
    negatives = int(np.asarray(neg, dtype=np.int64).sum())
    with np.errstate(invalid="ignore", over="ignore"):  # overflowed chunks: project_latlong rescales
        return part.reshape(h, chunks, n_m, 3).sum(axis=1), negatives


def project_native(images: np.ndarray, l_max: int, negatives: list | None = None) -> np.ndarray:
    """Coefficients (K, N, 3) float64 of K images (K, H, W, 3) in their native frame.

    Rows are independent in :func:`column_sums`, so K maps are one (K·H)-row kernel launch.
    ``negatives``, a list, receives the number of negative pixel values the kernel counted.
    """
    k, h, w, _ = images.shape
    s, neg = column_sums(images.reshape(k * h, w, 3), l_max)
    s = s.reshape(k, h, 2 * l_max + 1, 3)
    if negatives is not None:
        negatives.append(neg)
    a = theta_weights(h, l_max)  # (H, n_lm)
    phi = phi_factors(w, l_max)
    out = np.zeros((k, n_coeffs(l_max), 3))
    for col, (l, m) in enumerate(lm_pairs(l_max)):
        weights = a[:, col] * phi[m]
        out[:, sh_index(l, m)] = np.einsum("j,kjc->kc", weights, s[:, :, l_max + m])
        if m:
            out[:, sh_index(l, -m)] = np.einsum("j,kjc->kc", weights, s[:, :, l_max - m])
    return out


def native_to_world(coeffs: np.ndarray, l_max: int) -> np.ndarray:
    """World-frame coefficients (K, N, 3) from native-frame ones.

    The native basis is Z_lm(d) = Y_lm(Q d) with Q = NATIVE_FROM_WORLD, so the native
    coefficients are c' = B(Q) c (:mod:`shbake.frames`) and c = B(Qᵀ) c' per band.
    """
    return apply(band_matrices(NATIVE_FROM_WORLD.T, l_max), coeffs, axis=-2)


@backend.serialized
def project_latlong(image: np.ndarray, l_max: int, negatives: list | None = None) -> np.ndarray:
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
    native = project_native(maps, l_max, negatives)
    if not np.isfinite(native).all() and np.isfinite(maps).all():
        # finite pixels near float32's maximum overflow the float32 running sums: project the
        # map scaled by an exact power of two (peak → 2^64) and scale the float64 result back
        # (only texels below peak·2^-190 lose precision; they are far below its rounding)
        exp = math.frexp(float(np.abs(maps).max()))[1]
        native = project_native(np.ldexp(maps, 64 - exp).astype(np.float32), l_max)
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

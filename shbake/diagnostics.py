"""Diagnostics of band-limited irradiance: what every bake records about its E(n).

The minimum of E over the sphere and where it is, the fraction of the sphere where E < 0, and
the truncation error of E predicted from the map's higher bands.

* The minimum is found robustly: E at 16384 Fibonacci-sphere points, then a local refinement from
  the 8 lowest.  Each seed is refined by shrinking caps: 64 points on a cap of radius r around
  the best point, keep the best, halve r, 30 times (r from 2° to ~1e-9 rad).  All seeds of all
  channels refine in one Dr.Jit kernel (:func:`_refine`, a symbolic loop per seed).
* The negative fraction is the share of those evenly spread points (each stands for 4π/16384
  sr) where E < 0.
* Truncation: with coefficients to l_high = max(8, 2·l_max + 4) > l_max from the same projection
  (:func:`diagnostic_order`), the RMS over the
  sphere of E_{<=l_high} - E_{<=l_max} is sqrt(Σ_{l_max<l<=l_high} Â_l² Σ_m |L_lm|² / 4π)
  (orthonormality), relative to the mean E = Â_0 L_00 / (2√π) [1].  A band window's cost
  (:mod:`shbake.windows`) is the same figure with each band of the model scaled by w_l
  (:func:`window_cost`).

References
----------
[1] R. Ramamoorthi, P. Hanrahan. An Efficient Representation for Irradiance Environment Maps.
    SIGGRAPH 2001 (Â_l).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from . import backend
from .basis import sh_eval
from .color import luminance_coeffs
from .conventions import L_MAX_LIMIT, per_index
from .irradiance import a_hat_per_index
from .provenance import Diagnostics, Figures
from .reconstruct import basis_matrix, eval_sh


def high_order(l_max: int) -> int:
    """The reference order of ``shbake compare`` (which renders anyway): max(16, 3·l_max)."""
    return min(L_MAX_LIMIT, max(16, 3 * l_max))


def diagnostic_order(l_max: int) -> int:
    """The order every bake projects to for its truncation figure: max(8, 2·l_max + 4).

    Â_l falls like l^-2.5, so for l_max 2 the bands above 8 hold at most ~4 % of the truncation
    MSE even for a point-like sun (Σ Â_l²(2l+1) over l = 9..16 vs 3..8), i.e. the figure is
    low by at most ~2 %; at 16 bands the projection of a 4096×2048 map took 3× as long."""
    return min(L_MAX_LIMIT, max(8, 2 * l_max + 4))


#: What the figures measure (recorded with them).
MEASURE = "luminance (Rec.709) for the RMS figures; per channel for min and negative fraction"


def diagnose(high: np.ndarray, l_max: int, weights: np.ndarray | None = None,
             taken: np.ndarray | None = None, lights=()) -> Diagnostics:
    """The :class:`~shbake.provenance.Diagnostics` of coefficients ``high`` (to l_high) used up to l_max with window
    ``weights`` (None: no window).  With ``taken`` (the exact coefficients of radiance taken out
    as ``lights``, :mod:`shbake.lights`) the figures are those of SH of the rest plus the
    lights, and ``without_lights`` holds the plain figures beside them."""
    w = np.ones(l_max + 1) if weights is None else weights
    a = a_hat_per_index(l_max)[:, None]
    rest = high if taken is None else high - taken
    rad = rest[: (l_max + 1) ** 2] * per_index(w)[:, None]
    mins, dirs, neg = minimum(rad * a, lights=lights)
    l_high = math.isqrt(len(high)) - 1
    trunc = split_error(high, high - rest, lights, l_max) if l_high > l_max else None
    reason = {} if trunc is not None or l_high <= l_max else {"truncation_rel_rmse_reason": NO_MEAN}
    out = Diagnostics(min_irradiance=mins, min_direction=dirs, negative_fraction=neg,
                      truncation_rel_rmse=trunc, **reason, l_high=l_high, measure=MEASURE)
    if taken is not None and not lights and not taken.any():  # nothing taken: the same map
        out = dataclasses.replace(out, without_lights=Figures(
            min_irradiance=mins, min_direction=dirs, negative_fraction=neg,
            truncation_rel_rmse=trunc))
    elif taken is not None:
        p_min, p_dir, p_neg = minimum(high[: (l_max + 1) ** 2] * per_index(w)[:, None] * a)
        out = dataclasses.replace(out, without_lights=Figures(
            min_irradiance=p_min, min_direction=p_dir, negative_fraction=p_neg,
            truncation_rel_rmse=window_cost(high, l_max, np.ones(l_max + 1))
            if l_high > l_max else None))
    return out


N_DENSE = 16384
#: Why a relative figure is null (a strict-JSON null, never NaN).
NO_MEAN = "undefined: the map's mean irradiance (luminance) is not positive"


@functools.lru_cache(maxsize=1)
def _dense() -> np.ndarray:
    d = fibonacci_sphere(N_DENSE)
    d.setflags(write=False)
    return d


def fibonacci_sphere(n: int) -> np.ndarray:
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    r = np.sqrt(1 - z * z)
    phi = math.pi * (3 - math.sqrt(5)) * k
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)


#: Candidates per refinement step, and the first cap's angular radius.
CAP_POINTS = 64
CAP_RADIUS = math.radians(2.0)
#: Cap points evaluated per loop iteration (same points, same order, same answer): independent
#: evaluations overlap in the CPU's pipeline; at l_max 8 one point per iteration was latency
#: bound (2 measured as fast as 4, with half the tracing; 8 and 16 were slower).
CAP_UNROLL = 2


@backend.serialized
def _refine(e_coeffs: np.ndarray, seeds: np.ndarray, steps: int, lights=()) -> tuple:
    """Shrinking-cap refinement of every seed of every channel, in one Dr.Jit kernel.

    One thread per (channel, seed); a symbolic loop over ``steps`` × CAP_POINTS points
    (CAP_UNROLL an iteration): each step evaluates E at CAP_POINTS points of a cap (Fibonacci
    spiral, radius r) around the current centre, moves the centre to the lowest point (the
    centre itself wins ties), and halves r.  ``seeds``: (C, S, 3) unit vectors; ``lights`` add
    E⊥ max(0, n·s) per channel.  Returns (values (C, S), directions (C, S, 3)).
    """
    t = backend.arrays()
    import drjit as dr

    c_count, s_count, _ = seeds.shape
    n, l_max = len(e_coeffs), math.isqrt(len(e_coeffs)) - 1
    F = t.Float64
    table = F(np.ascontiguousarray(np.asarray(e_coeffs, np.float64).T).ravel())  # [channel][k]
    tid = dr.arange(t.UInt32, c_count * s_count)
    channel = tid // s_count
    base = channel * n
    powers = F(np.ascontiguousarray([[light.irradiance[c] for c in range(c_count)]
                                     for light in lights], np.float64).ravel())  # [light][channel]

    # each thread's coefficients and light powers, gathered once before the loop (loop-invariant)
    coef = [dr.gather(F, table, base + k) for k in range(n)]
    power = [dr.gather(F, powers, channel + k * c_count) for k in range(len(lights))]

    def energy(x, y, z):
        ys = sh_eval(x, y, z, l_max)
        acc = F(0.0)
        for yk, ck in zip(ys, coef):
            acc = dr.fma(yk, ck, acc)
        for light, pk in zip(lights, power):
            sx, sy, sz = (float(v) for v in light.direction)
            cos = dr.maximum(dr.fma(x, sx, dr.fma(y, sy, z * sz)), 0.0)
            acc = dr.fma(cos, pk, acc)
        return acc

    flat = np.ascontiguousarray(seeds.reshape(-1, 3), np.float64)
    bx, by, bz = (F(flat[:, a]) for a in range(3))
    bv = energy(bx, by, bz)
    angles = [F(a) for a in _cap_angles(steps)]
    i = t.UInt32(0)
    state = (i, bx, by, bz, bv, bx, by, bz, bv)

    per = CAP_POINTS // CAP_UNROLL

    def cond(i, *rest):
        return i < steps * per

    def body(i, bx, by, bz, bv, cx, cy, cz, cv):
        q = i % per
        first = q == 0
        cx, cy, cz, cv = (dr.select(first, b, v) for b, v in ((bx, cx), (by, cy), (bz, cz), (bv, cv)))
        # the tangent frame of the centre, as _cap built it: t = z unless the centre is near z
        near = dr.abs(bz) >= 0.9
        tx, tz = dr.select(near, 1.0, 0.0), dr.select(near, 0.0, 1.0)
        ux, uy, uz = by * tz, bz * tx - bx * tz, -by * tx  # centre × t
        un = dr.rsqrt(ux * ux + uy * uy + uz * uz)
        ux, uy, uz = ux * un, uy * un, uz * un
        vx, vy, vz = by * uz - bz * uy, bz * ux - bx * uz, bx * uy - by * ux  # centre × u
        for j in range(CAP_UNROLL):  # independent points: their evaluations overlap (ILP)
            at = i * CAP_UNROLL + j  # = step · CAP_POINTS + point
            sa, ca, sp, cp = (dr.gather(F, tab, at) for tab in angles)
            dx = ca * bx + sa * (cp * ux + sp * vx)
            dy = ca * by + sa * (cp * uy + sp * vy)
            dz = ca * bz + sa * (cp * uz + sp * vz)
            dn = dr.rsqrt(dx * dx + dy * dy + dz * dz)
            dx, dy, dz = dx * dn, dy * dn, dz * dn
            val = energy(dx, dy, dz)
            better = val < cv  # in spiral order, strict: the earlier point wins ties
            cx, cy, cz, cv = (dr.select(better, d, o) for d, o in ((dx, cx), (dy, cy), (dz, cz), (val, cv)))
        last = q == per - 1  # the step ends: move the centre, halve the radius
        bx, by, bz, bv = (dr.select(last, d, o) for d, o in ((cx, bx), (cy, by), (cz, bz), (cv, bv)))
        return i + 1, bx, by, bz, bv, cx, cy, cz, cv

    out = dr.while_loop(state, cond, body)
    _, bx, by, bz, bv = out[:5]
    dr.eval(bx, by, bz, bv)
    dirs = np.stack([np.asarray(v, np.float64) for v in (bx, by, bz)], -1)
    return np.asarray(bv, np.float64).reshape(c_count, s_count), dirs.reshape(c_count, s_count, 3)


@functools.lru_cache(maxsize=4)
def _cap_angles(steps: int) -> tuple:
    """sin and cos of the cap points' angle from the centre, r·√(k/CAP_POINTS) with r =
    CAP_RADIUS·2^-step, and of their spiral angle, golden·k (k = point + ½), for every step and
    point of :func:`_refine`: four (steps · CAP_POINTS,) float64 tables in loop order.  A table
    lookup costs the loop less than two float64 sincos per point."""
    k = np.arange(CAP_POINTS) + 0.5
    radius = CAP_RADIUS * 0.5 ** np.arange(steps)[:, None]  # exact: halving
    ang = (radius * np.sqrt(k / CAP_POINTS)).ravel()
    spiral = np.tile(math.pi * (3.0 - math.sqrt(5.0)) * k, steps)
    return np.sin(ang), np.cos(ang), np.sin(spiral), np.cos(spiral)


#: Up to this l_max the dense normals' basis is cached ((l+1)² × 16384 float64: 10 MB at 8,
#: 38 MB at 16); above it E is evaluated afresh by :func:`shbake.reconstruct.eval_sh`.
DENSE_CACHE_L_MAX = 16


@functools.lru_cache(maxsize=2)
def _dense_basis(l_max: int) -> np.ndarray:
    """Y_k at the dense normals as an (N, Q) read-only matrix: E there is one matmul."""
    b = np.ascontiguousarray(basis_matrix(_dense(), l_max).T)
    b.setflags(write=False)
    return b


def dense_irradiance(e_coeffs: np.ndarray, lights=()) -> np.ndarray:
    """E at the :data:`N_DENSE` normals of :func:`_dense`, (C, Q): SH coefficients (N, C) plus
    directional ``lights``."""
    c = np.asarray(e_coeffs, np.float64)
    l_max = math.isqrt(len(c)) - 1
    if l_max <= DENSE_CACHE_L_MAX:
        e = c.T @ _dense_basis(l_max)
    else:
        e = np.ascontiguousarray(eval_sh(c, _dense()).T)
    for light in lights:  # each E⊥ max(0, n·s) (shbake.lights.Light)
        e += light.irradiance_at(_dense())[:, : e.shape[0]].T
    return e


def minimum(e_coeffs: np.ndarray, seeds: int = 8, steps: int = 30, lights=()):
    """(min E, direction, negative fraction) per channel of irradiance coefficients (N, C), plus
    directional ``lights`` (each E⊥ max(0, n·s), :mod:`shbake.lights`).

    E at :data:`N_DENSE` evenly spread normals, then the ``seeds`` lowest of each channel
    refined together in one Dr.Jit kernel (:func:`_refine`)."""
    dense = _dense()
    e = dense_irradiance(e_coeffs, lights)  # (C, Q)
    low = np.argpartition(e, seeds - 1, axis=1)[:, :seeds]  # the seeds lowest, in any order
    order = np.take_along_axis(low, np.argsort(np.take_along_axis(e, low, 1), 1, kind="stable"), 1)
    vals, dirs = _refine(np.asarray(e_coeffs, np.float64), dense[order], steps, lights)
    best = vals.argmin(axis=1)
    mins = [float(vals[c, best[c]]) for c in range(e.shape[0])]
    where = [[float(v) for v in dirs[c, best[c]]] for c in range(e.shape[0])]
    return mins, where, [float(np.mean(e[c] < 0)) for c in range(e.shape[0])]



def window_cost(high: np.ndarray, l_max: int, weights: np.ndarray) -> float:
    """RMS over the sphere of E_windowed(<= l_max) - E(<= l_high), relative to mean E (luminance);
    None where the mean E is not positive (the figure is undefined: :data:`NO_MEAN`)."""
    n = len(high)
    w = np.zeros(n)
    w[: (l_max + 1) ** 2] = per_index(weights)
    return model_error(high, w[:, None] * high)


def noisy_truncation(batches: np.ndarray, l_max: int) -> tuple:
    """The truncation figure of a Monte-Carlo estimate from its independent batches (B, N_high,
    3): (RMS over the sphere of E(<= l_max) - E(<= l_high), relative to mean E, with the noise
    taken out; the noise's own share of the plain figure), in luminance, both None where mean
    E is not positive.

    The plain figure (:func:`window_cost`) of a noisy mean is high by its noise: E[m²] = μ² + σ²
    per coefficient.  So each band term Â_l² m_lm² is replaced by Â_l² (m_lm² - s_lm²), s² the
    batches' variance of the mean (unbiased), the sum clipped at 0; the noise figure is
    sqrt(Σ Â_l² s_lm² / 4π) / mean E over the same bands."""
    lum = np.stack([luminance_coeffs(b) for b in np.asarray(batches, np.float64)])  # (B, N)
    m, var = lum.mean(axis=0), lum.var(axis=0, ddof=1) / lum.shape[0]
    l_high = math.isqrt(lum.shape[1]) - 1
    a = a_hat_per_index(l_high)
    hi = slice((l_max + 1) ** 2, None)
    mean_e = a[0] * m[0] / (2 * math.sqrt(math.pi))
    if not mean_e > 0:
        return None, None
    signal = float(np.sum(a[hi] ** 2 * (m[hi] ** 2 - var[hi]))) / (4 * math.pi)
    noise = float(np.sum(a[hi] ** 2 * var[hi])) / (4 * math.pi)
    return math.sqrt(max(signal, 0.0)) / mean_e, math.sqrt(noise) / mean_e


def split_error(high: np.ndarray, taken: np.ndarray, lights, l_max: int) -> float | None:
    """:func:`model_error` of SH + directional lights: the model is the SH of the rest
    (``high - taken``, the radiance the ``lights`` took out, :mod:`shbake.lights`) kept to
    l_max, plus each light as a delta, E⊥ Y_lm(s) to l_high."""
    l_high = math.isqrt(len(high)) - 1
    keep = np.zeros((len(high), 1))
    keep[: (l_max + 1) ** 2] = 1.0
    deltas = sum((light.coeffs(l_high) for light in lights), np.zeros_like(high))
    return model_error(high, keep * (high - taken) + deltas)


def model_error(high: np.ndarray, model: np.ndarray) -> float | None:
    """RMS over the sphere of E_model - E, relative to mean E, in luminance, from radiance SH of
    the map (``high``, to l_high) and of a model of it (same shape): Parseval,
    sqrt(Σ Â_l² |L_lm - M_lm|² / 4π) / (Â_0 L_00 / 2√π).  None where mean E is not positive."""
    lum = luminance_coeffs(high)
    l_high = math.isqrt(len(lum)) - 1
    a = a_hat_per_index(l_high)
    mse = float(np.sum((a * (lum - luminance_coeffs(model))) ** 2)) / (4 * math.pi)
    mean_e = a[0] * lum[0] / (2 * math.sqrt(math.pi))
    return math.sqrt(mse) / mean_e if mean_e > 0 else None  # relative to nothing: undefined

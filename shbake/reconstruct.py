"""Reconstruction: f(d) = Σ_k c_k Y_k(d) at many directions, in one Dr.Jit kernel.

The coefficients enter the kernel as an array (gathered), not as literals, so one compiled
kernel serves every coefficient set of the same l_max.  The recurrences run in float64: in
float32 their error grows like l·ε (measured 8e-6 of the basis scale at l = 32, see
``tests/test_basis.py``), in float64 it stays at rounding level for every l <= 32.
"""

from __future__ import annotations

import math

import numpy as np

from . import backend
from .basis import sh_eval
from .errors import InputError


def as_directions(dirs, where: str) -> np.ndarray:
    """(..., 3) float64 unit vectors from user input: normalized; zero or non-finite refused."""
    d = np.asarray(dirs, dtype=np.float64)
    if d.ndim == 0 or d.shape[-1] != 3:
        raise InputError(f"{where}: directions must have shape (..., 3), got {d.shape}")
    norm = np.linalg.norm(d, axis=-1, keepdims=True)
    bad = ~np.isfinite(norm[..., 0]) | (norm[..., 0] == 0)
    if bad.any():
        first = np.argwhere(bad)[0]
        raise InputError(f"{where}: {int(bad.sum())} direction(s) are zero or not finite "
                         f"(first at index {tuple(int(i) for i in first)})")
    return d / norm


@backend.serialized
def basis_matrix(dirs: np.ndarray, l_max: int) -> np.ndarray:
    """The basis at many unit directions (M, 3) → (M, N) float64, evaluated by Dr.Jit."""
    t = backend.arrays()
    import drjit as dr

    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    ys = sh_eval(*(t.Float64(np.ascontiguousarray(d[:, k])) for k in range(3)), l_max)
    dr.eval(*ys)
    return np.stack([np.broadcast_to(np.asarray(v, dtype=np.float64), (len(d),)) for v in ys], -1)


@backend.serialized
def eval_sh(coeffs: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Σ_k coeffs[k] Y_k(d) for unit directions (..., 3) → (..., C) float64 (C channels)."""
    t = backend.arrays()
    import drjit as dr

    c = np.asarray(coeffs, dtype=np.float64)
    if c.ndim == 1:
        c = c[:, None]
    n, ch = c.shape
    l_max = math.isqrt(n) - 1
    d = np.asarray(dirs, dtype=np.float64)
    shape = d.shape[:-1]
    flat = d.reshape(-1, 3)
    if flat.shape[0] == 0:
        return np.zeros(shape + (ch,))
    x, y, z = (t.Float64(np.ascontiguousarray(flat[:, i])) for i in range(3))
    table = t.Float64(np.ascontiguousarray(c).reshape(-1))
    basis = sh_eval(x, y, z, l_max)
    out = [t.Float64(0.0) for _ in range(ch)]
    for k, yk in enumerate(basis):
        for j in range(ch):
            out[j] = dr.fma(yk, dr.gather(t.Float64, table, t.UInt32(k * ch + j)), out[j])
    dr.eval(*out)
    res = np.stack([np.broadcast_to(np.asarray(o), (flat.shape[0],)) for o in out], axis=-1)
    return res.reshape(shape + (ch,))

"""Rotation of SH coefficients at any order, and the rotation helpers users need.

Meaning: rotating coefficients by R gives those of the lighting ``f'(ω) = f(R⁻¹ω)``, which is
what Mitsuba's ``envmap`` shows with ``to_world = R``.  With ``ω = Rσ``,
``c'_a = ∫ f(σ) Y_a(Rσ) dσ = Σ_b B_ab c_b`` where ``B_l(R)_ab = ∫ Y_la(Rσ) Y_lb(σ) dσ``: each
band l rotates by its own (2l+1)×(2l+1) orthogonal block and bands never mix [1, eq. 1.1].

Method: the integrand of ``B_l`` is a polynomial of degree 2l on the sphere, so the product rule
of Gauss–Legendre in z (l+1 nodes) times uniform φ (2l+2 nodes) computes it *exactly*, to
float64 rounding, for any l.  This is an exact alternative to the Ivanic–Ruedenberg recurrence
[1, 2]; the basis at the rotated nodes is evaluated by Dr.Jit (float64) for all rotations at once,
so thousands of rotations cost one kernel.  Band 1 is checked against its closed form, a signed
permutation of R's entries (``tests/test_rotate.py``).

References
----------
[1] J. Ivanic, K. Ruedenberg. Rotation Matrices for Real Spherical Harmonics. Direct
    Determination by Recursion. J. Phys. Chem. 100 (15), 1996; additions and corrections,
    J. Phys. Chem. A 102 (45), 1998.
[2] R. Green. Spherical Harmonic Lighting: The Gritty Details. GDC 2003 (ZYZ Euler angles).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from . import backend
from .basis import sh_eval_np, sphere_rule
from .reconstruct import basis_matrix
from .conventions import n_coeffs

#: Tolerance for accepting a matrix as a rotation (orthonormal, det +1).
ROTATION_TOL = 1e-4


def check_rotation(r, where: str = "rotation") -> np.ndarray:
    """(3, 3) or (n, 3, 3) float64 rotation(s), or ValueError with the measured deviation."""
    m = np.asarray(r, dtype=np.float64)
    if m.shape[-2:] != (3, 3) or m.ndim not in (2, 3):
        raise ValueError(f"{where}: R must have shape (3, 3) or (n, 3, 3), got {m.shape}")
    if not np.isfinite(m).all():
        raise ValueError(f"{where}: R has non-finite entries")
    dev = np.abs(np.swapaxes(m, -1, -2) @ m - np.eye(3)).max()
    det = np.linalg.det(m)
    worst_det = det.flat[np.abs(det - 1).argmax()] if np.ndim(det) else det
    if dev > ROTATION_TOL or abs(worst_det - 1) > ROTATION_TOL:
        raise ValueError(f"{where}: R must be a rotation (orthonormal, det +1, to "
                         f"{ROTATION_TOL:g}); got max |RᵀR - I| = {dev:.3g}, det = {worst_det:.6g}")
    return m


def axis_angle(axis, angle_deg: float) -> np.ndarray:
    """Rotation by ``angle_deg`` degrees about ``axis`` (right-handed), as Mitsuba's
    ``Transform4f().rotate(axis, angle)``; the axis is normalized first (Mitsuba does not)."""
    a = np.asarray(axis, dtype=np.float64)
    n = np.linalg.norm(a)
    if a.shape != (3,) or not np.isfinite(n) or n == 0:
        raise ValueError(f"axis_angle(): axis must be a non-zero 3-vector, got {axis!r}")
    x, y, z = a / n
    t = math.radians(angle_deg)
    c, s = math.cos(t), math.sin(t)
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return c * np.eye(3) + s * k + (1 - c) * np.outer((x, y, z), (x, y, z))


def _rz(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ry(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def euler_zyz_to_matrix(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """R = Rz(α)·Ry(β)·Rz(γ), angles in degrees."""
    a, b, g = (math.radians(v) for v in (alpha, beta, gamma))
    return _rz(a) @ _ry(b) @ _rz(g)


def matrix_to_euler_zyz(r) -> tuple[float, float, float]:
    """(α, β, γ) in degrees with R = Rz(α)·Ry(β)·Rz(γ), β in [0, 180].

    R22 = cos β, (R02, R12) = sin β (cos α, sin α), (R20, R21) = sin β (-cos γ, sin γ).  When
    R22 = ±1 (β = 0 or 180) only α ± γ is defined: γ = 0 is chosen and α taken from the
    upper-left block.
    """
    m = check_rotation(r, "matrix_to_euler_zyz()")
    beta = math.acos(max(-1.0, min(1.0, m[2, 2])))
    sb = math.sqrt(max(0.0, m[0, 2] ** 2 + m[1, 2] ** 2))
    if sb > 1e-9:
        alpha = math.atan2(m[1, 2], m[0, 2])
        gamma = math.atan2(m[2, 1], -m[2, 0])
    elif m[2, 2] > 0:  # β = 0: R = Rz(α + γ)
        alpha, gamma = math.atan2(m[1, 0], m[0, 0]), 0.0
    else:  # β = π: R = Rz(α) Ry(π) = [[-cos α, -sin α, 0], [-sin α, cos α, 0], [0, 0, -1]]
        alpha, gamma = math.atan2(-m[0, 1], -m[0, 0]), 0.0
    return math.degrees(alpha), math.degrees(beta), math.degrees(gamma)


@functools.lru_cache(maxsize=None)
def _rule(l_max: int):
    """Nodes of the exact sphere rule and the weighted basis there: (Q, 3), (Q, N)."""
    d, w = sphere_rule(l_max)
    return d, sh_eval_np(d, l_max) * w[:, None]


@backend.serialized
def rotation_matrices(r, l_max: int) -> list:
    """Per-band blocks B_l(R), l = 0..l_max: (2l+1, 2l+1) for one R, (n, 2l+1, 2l+1) for n.

    ``c' = B_l c_l`` per band rotates coefficients (module docstring).  Exact to float64
    rounding; all rotations are evaluated in one Dr.Jit kernel.
    """
    from .conventions import check_l_max

    l_max = check_l_max(l_max, "rotation_matrices()")
    m = check_rotation(r, "rotation_matrices()")
    single = m.ndim == 2
    m = m.reshape(-1, 3, 3)
    d, wy = _rule(l_max)
    pts = np.einsum("rij,qj->rqi", m, d).reshape(-1, 3)  # R σ_q for every rotation
    nq = d.shape[0]
    y = basis_matrix(pts, l_max).reshape(len(m), nq, -1)  # all rotations in one kernel
    out = []
    for l in range(l_max + 1):
        ya = np.swapaxes(y[:, :, l * l:(l + 1) ** 2], 1, 2)  # (n, 2l+1, Q): Y_la(R σ_q)
        block = ya @ wy[:, l * l:(l + 1) ** 2]  # Σ_q Y_la(Rσ_q) w_q Y_lb(σ_q)
        out.append(block[0] if single else block)
    return out


def rotate_coeffs(coeffs, r) -> np.ndarray:
    """Rotate coefficient sets by R: coeffs (N, ...) with one R, or (n, N, ...) with n R's."""
    c = np.asarray(coeffs, dtype=np.float64)
    m = np.asarray(r, dtype=np.float64)
    batched = m.ndim == 3
    n = c.shape[1] if batched else c.shape[0]
    l_max = math.isqrt(n) - 1
    if n_coeffs(l_max) != n:
        raise ValueError(f"rotate_coeffs(): coefficient count must be (l_max+1)**2, got {n}")
    out = np.empty_like(c)
    for l, b in enumerate(rotation_matrices(m, l_max)):
        sl = slice(l * l, (l + 1) ** 2)
        if batched:
            out[:, sl] = np.einsum("nab,nb...->na...", b, c[:, sl])
        else:
            out[sl] = np.einsum("ab,b...->a...", b, c[sl])
    return out

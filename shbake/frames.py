"""Frame algebra: SH coefficients under any orthogonal change of directions, in one module.

For an orthogonal 3×3 matrix M (a rotation, a reflection, a change of axes), every band l of the
real basis transforms by its own (2l+1)×(2l+1) orthogonal block [1, eq. 1.1]:

    Y_l(M d) = B_l(M) Y_l(d),        B_l(M)_ab = ∫ Y_la(M σ) Y_lb(σ) dσ.

Applying the blocks (:func:`apply`) to the coefficients c of a function f gives those of
``f'(ω) = f(M⁻¹ ω)``: ``c'_a = ∫ f(σ) Y_a(M σ) dσ = Σ_b B_ab c_b``.  That one rule serves every
user of frame changes:

==================  ===========================================================================
rotation            ``to_world = R`` of Mitsuba's envmap: ``c' = B(R) c`` (:func:`rotate_coeffs`)
projection          a lat-long map's native frame Q (``conventions.NATIVE_FROM_WORLD``):
                    native coefficients are ``B(Q) c``, so ``c = B(Qᵀ) c'`` (``project.py``)
cube texels         face f is the canonical face under the signed permutation M_f:
                    ``c = Σ_f B(M_f) c_f`` (``texels.py``)
mirrors             a file made mirrored in one axis: ``B`` of that reflection, a diagonal of
                    ±1 (:func:`mirror_signs`)
export frames       a target engine's axes M (:data:`FRAMES`): ``c' = B(M) c`` (:mod:`shbake.export`)
==================  ===========================================================================

Method: the integrand of ``B_l`` is a polynomial of degree 2l on the sphere, so the product rule
of Gauss–Legendre in z (l+1 nodes) × uniform φ (2l+2 nodes) (``basis.sphere_rule``) computes it
exactly, to float64 rounding, for any l.  This is an exact alternative to the Ivanic–Ruedenberg
recurrence [1, 2] and reuses the one basis implementation.  :func:`band_matrices` evaluates the
basis at the rotated nodes with numpy for one matrix (cached) and with Dr.Jit (float64) for a
batch of n matrices in one kernel; both contract with the same weights (:func:`_contract`).

Euler angles are ZYZ, ``R = Rz(α)·Ry(β)·Rz(γ)`` [3]; :func:`axis_angle` is Mitsuba's
``Transform4f().rotate(axis, angle)`` with the axis normalized.

References
----------
[1] J. Ivanic, K. Ruedenberg. Rotation Matrices for Real Spherical Harmonics. Direct
    Determination by Recursion. J. Phys. Chem. 100 (15), 1996; additions and corrections,
    J. Phys. Chem. A 102 (45), 1998.
[2] P.-P. Sloan. Stupid Spherical Harmonics (SH) Tricks. GDC 2008 (rotation of SH vectors).
[3] R. Green. Spherical Harmonic Lighting: The Gritty Details. GDC 2003 (ZYZ Euler angles).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from .basis import sh_eval_np, sphere_rule
from .conventions import check_l_max, n_coeffs
from .errors import UsageError
from .reconstruct import basis_matrix

#: Tolerance for accepting a matrix as orthogonal (and, for a rotation, det +1).
ORTHOGONAL_TOL = 1e-4

#: Named frames of engines and tools, as maps from shbake's world (x, y, z) to theirs.
FRAMES = {
    "y-up": np.eye(3),                                               # shbake's, Mitsuba's world
    "y-up-left": np.diag([1.0, 1.0, -1.0]),                          # left-handed, +y up
    "z-up": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),  # (x, -z, y)
}
#: Axes a mirror can reflect.
MIRROR_AXES = ("x", "y", "z")


# ----------------------------------------------------------------------------------------------
# Matrices: checks, named frames, mirrors, Euler angles
# ----------------------------------------------------------------------------------------------
def check_orthogonal(m, where: str = "matrix", rotation: bool = False) -> np.ndarray:
    """(3, 3) or (n, 3, 3) float64 orthogonal matrices (det +1 too with ``rotation``).

    Parameters
    ----------
    m : array_like
        One matrix (3, 3) or a batch (n, 3, 3).
    where : str
        What to name in the error message (an option or function).
    rotation : bool
        Also require det = +1.

    Returns
    -------
    numpy.ndarray
        The matrices as float64.

    Raises
    ------
    UsageError
        Wrong shape, non-finite entries, or not orthogonal (det +1) to :data:`ORTHOGONAL_TOL`;
        the message gives the measured deviation.
    """
    a = np.asarray(m, dtype=np.float64)
    what = "a rotation (orthonormal, det +1" if rotation else "orthogonal (orthonormal"
    if a.ndim not in (2, 3) or a.shape[-2:] != (3, 3):
        raise UsageError(f"{where}: R must have shape (3, 3) or (n, 3, 3), got {a.shape}")
    if not np.isfinite(a).all():
        raise UsageError(f"{where}: R has non-finite entries")
    dev = float(np.abs(np.swapaxes(a, -1, -2) @ a - np.eye(3)).max())
    dets = np.atleast_1d(np.linalg.det(a))
    err = np.abs(dets - 1) if rotation else np.abs(np.abs(dets) - 1)
    worst = float(dets[err.argmax()])
    if dev > ORTHOGONAL_TOL or err.max() > ORTHOGONAL_TOL:
        raise UsageError(f"{where}: R must be {what}, to {ORTHOGONAL_TOL:g}); got max |RᵀR - I| "
                         f"= {dev:.3g}, det = {worst:.6g}")
    return a


def check_rotation(r, where: str = "rotation") -> np.ndarray:
    """:func:`check_orthogonal` with det +1: (3, 3) or (n, 3, 3) float64 rotations.

    Parameters
    ----------
    r : array_like
        One rotation (3, 3) or a batch (n, 3, 3).
    where : str
        What to name in the error message.

    Returns
    -------
    numpy.ndarray
        The rotations as float64.

    Raises
    ------
    UsageError
        Not a rotation; the message gives the measured deviation.
    """
    return check_orthogonal(r, where, rotation=True)


def mirror_matrix(axis: str) -> np.ndarray:
    """The reflection of one axis ("x": x → -x, ...) as a 3×3 matrix.

    Parameters
    ----------
    axis : {"x", "y", "z"}
        The axis to reflect.

    Returns
    -------
    numpy.ndarray
        diag(±1, ±1, ±1) with -1 at ``axis``.

    Raises
    ------
    UsageError
        ``axis`` is not one of :data:`MIRROR_AXES`.
    """
    if axis not in MIRROR_AXES:
        raise UsageError(f"mirror must be one of {', '.join(MIRROR_AXES)}, got {axis!r}")
    return np.diag([-1.0 if a == axis else 1.0 for a in MIRROR_AXES])


def frame_matrix(frame: str, mirror: str | None = None) -> np.ndarray:
    """The matrix of a named frame (:data:`FRAMES`), with one more axis mirrored.

    Parameters
    ----------
    frame : str
        A name in :data:`FRAMES`.
    mirror : {"x", "y", "z"}, optional
        Reflect this axis of the target frame as well.

    Returns
    -------
    numpy.ndarray
        M with target = M · world.

    Raises
    ------
    UsageError
        Unknown frame or mirror axis.
    """
    if frame not in FRAMES:
        raise UsageError(f"frame must be one of {', '.join(FRAMES)}, got {frame!r}")
    m = FRAMES[frame].copy()
    return m if not mirror else mirror_matrix(mirror) @ m


def axis_angle(axis, angle_deg: float) -> np.ndarray:
    """Rotation by ``angle_deg`` degrees about ``axis`` (right-handed).

    As Mitsuba's ``Transform4f().rotate(axis, angle)``, except that the axis is normalized
    first (Mitsuba expects a unit axis).

    Parameters
    ----------
    axis : array_like
        A non-zero 3-vector.
    angle_deg : float
        The angle in degrees.

    Returns
    -------
    numpy.ndarray
        The (3, 3) rotation matrix.

    Raises
    ------
    UsageError
        A zero, non-finite or wrongly shaped axis, or a non-finite angle.
    """
    a = np.asarray(axis, dtype=np.float64)
    n = float(np.linalg.norm(a)) if a.shape == (3,) else 0.0
    if a.shape != (3,) or not math.isfinite(n) or n == 0:
        raise UsageError(f"axis_angle(): axis must be a non-zero 3-vector, got {axis!r}")
    if not math.isfinite(float(angle_deg)):
        raise UsageError(f"axis_angle(): angle must be finite, got {angle_deg!r}")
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
    """R = Rz(α)·Ry(β)·Rz(γ) [3], angles in degrees.

    Parameters
    ----------
    alpha, beta, gamma : float
        The ZYZ Euler angles in degrees.

    Returns
    -------
    numpy.ndarray
        The (3, 3) rotation matrix.

    Raises
    ------
    UsageError
        A non-finite angle.
    """
    if not all(math.isfinite(float(v)) for v in (alpha, beta, gamma)):
        raise UsageError(f"euler_zyz_to_matrix(): angles must be finite, got "
                         f"{(alpha, beta, gamma)}")
    a, b, g = (math.radians(v) for v in (alpha, beta, gamma))
    return _rz(a) @ _ry(b) @ _rz(g)


def matrix_to_euler_zyz(r) -> tuple[float, float, float]:
    """(α, β, γ) in degrees with R = Rz(α)·Ry(β)·Rz(γ), β in [0, 180].

    R22 = cos β, (R02, R12) = sin β (cos α, sin α), (R20, R21) = sin β (-cos γ, sin γ).  When
    R22 = ±1 (β = 0 or 180) only α ± γ is defined: γ = 0 is chosen and α taken from the
    upper-left block.

    Parameters
    ----------
    r : array_like
        A (3, 3) rotation.

    Returns
    -------
    tuple of float
        (α, β, γ) in degrees.

    Raises
    ------
    UsageError
        ``r`` is not a rotation.
    """
    m = check_rotation(r, "matrix_to_euler_zyz()")
    if m.ndim != 2:
        raise UsageError(f"matrix_to_euler_zyz(): R must have shape (3, 3), got {m.shape}")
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


# ----------------------------------------------------------------------------------------------
# Band matrices and their application
# ----------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _rule(l_max: int):
    """Nodes (Q, 3) of the exact sphere rule and the weighted basis there (Q, N)."""
    d, w = sphere_rule(l_max)
    return d, sh_eval_np(d, l_max) * w[:, None]


def _contract(y_moved: np.ndarray, l_max: int) -> list:
    """Blocks Σ_q Y_la(M σ_q) w_q Y_lb(σ_q) from the basis at the moved nodes (..., Q, N)."""
    _, wy = _rule(l_max)
    out = []
    for l in range(l_max + 1):
        sl = slice(l * l, (l + 1) ** 2)
        out.append(np.swapaxes(y_moved[..., sl], -1, -2) @ wy[:, sl])
    return out


@functools.lru_cache(maxsize=256)
def _cached_blocks(key: tuple, l_max: int) -> tuple:
    m = np.array(key).reshape(3, 3)
    d, _ = _rule(l_max)
    blocks = _contract(sh_eval_np(d @ m.T, l_max), l_max)
    for b in blocks:
        b.setflags(write=False)
    return tuple(blocks)


def band_matrices(matrix, l_max: int) -> list:
    """Per-band blocks B_l(M), l = 0..l_max, with ``Y_l(M d) = B_l(M) Y_l(d)``.

    Exact to float64 rounding for any l (module docstring).  One matrix is evaluated in numpy
    and cached; a batch of n matrices in one Dr.Jit float64 kernel.

    Parameters
    ----------
    matrix : array_like
        An orthogonal (3, 3) matrix, or a batch (n, 3, 3).
    l_max : int
        Highest band, in [0, 32].

    Returns
    -------
    list of numpy.ndarray
        Block l is (2l+1, 2l+1) for one matrix (read-only), (n, 2l+1, 2l+1) for a batch.

    Raises
    ------
    UsageError
        ``matrix`` is not orthogonal, or ``l_max`` is out of range.
    """
    l_max = check_l_max(l_max, "band_matrices()")
    m = check_orthogonal(matrix, "band_matrices()")
    if m.ndim == 2:
        return list(_cached_blocks(tuple(m.ravel().round(15)), l_max))
    return _batched_blocks(m, l_max)


def _batched_blocks(m: np.ndarray, l_max: int) -> list:
    d, _ = _rule(l_max)
    pts = np.einsum("rij,qj->rqi", m, d).reshape(-1, 3)  # M σ_q for every matrix
    y = basis_matrix(pts, l_max).reshape(len(m), len(d), -1)  # all of them in one kernel
    return _contract(y, l_max)


def apply(blocks, coeffs, axis: int = 0) -> np.ndarray:
    """Apply per-band blocks to coefficients: ``c'_l = B_l c_l`` for every band.

    Parameters
    ----------
    blocks : list of numpy.ndarray
        From :func:`band_matrices`: one set (2l+1, 2l+1), or a batch (n, 2l+1, 2l+1).
    coeffs : array_like
        Coefficients with N = (l_max+1)² along ``axis`` (l_max = len(blocks) - 1); with
        batched blocks, (n, N, ...): one set per matrix.
    axis : int
        The coefficient axis, for one set of blocks (default 0: (N, ...)).

    Returns
    -------
    numpy.ndarray
        The transformed coefficients, float64, same shape.
    """
    c = np.asarray(coeffs, dtype=np.float64)
    n = n_coeffs(len(blocks) - 1)
    out = np.empty_like(c)
    with np.errstate(invalid="ignore"):  # NaN pixels are reported by bake(), not here
        if blocks[0].ndim == 3:
            assert c.shape[:2] == (blocks[0].shape[0], n), "apply(): one set per matrix"
            for l, b in enumerate(blocks):
                sl = slice(l * l, (l + 1) ** 2)
                out[:, sl] = np.einsum("nab,nb...->na...", b, c[:, sl])
            return out
        cm, om = np.moveaxis(c, axis, 0), np.moveaxis(out, axis, 0)
        assert cm.shape[0] == n, "apply(): blocks and coefficients differ in l_max"
        for l, b in enumerate(blocks):
            sl = slice(l * l, (l + 1) ** 2)
            om[sl] = np.tensordot(b, cm[sl], axes=1)
    return out


def transform(coeffs, matrix) -> np.ndarray:
    """Coefficients of ``f'(ω) = f(M⁻¹ ω)`` from those of f: ``apply(band_matrices(M), c)``.

    Parameters
    ----------
    coeffs : array_like
        (N, ...) coefficients.
    matrix : array_like
        An orthogonal (3, 3) matrix.

    Returns
    -------
    numpy.ndarray
        The transformed coefficients, same shape.

    Raises
    ------
    UsageError
        ``matrix`` is not orthogonal, or the coefficient count is not (l_max+1)².
    """
    c = np.asarray(coeffs, dtype=np.float64)
    return apply(band_matrices(matrix, _l_max_of(c.shape[0], "transform()")), c)


def mirror_signs(axis: str, l_max: int) -> np.ndarray:
    """Per-index signs s_k with ``Y_k(M d) = s_k Y_k(d)`` for the reflection of one axis.

    A reflection's band matrices are diagonal, so mirroring is a sign per coefficient.

    Parameters
    ----------
    axis : {"x", "y", "z"}
        The reflected axis.
    l_max : int
        Highest band.

    Returns
    -------
    numpy.ndarray
        (N,) read-only array of ±1.

    Raises
    ------
    UsageError
        Unknown axis or l_max out of range.
    """
    return _mirror_signs(axis, check_l_max(l_max, "mirror_signs()"))


@functools.lru_cache(maxsize=None)
def _mirror_signs(axis: str, l_max: int) -> np.ndarray:
    signs = np.concatenate([np.diag(b) for b in band_matrices(mirror_matrix(axis), l_max)])
    assert np.allclose(np.abs(signs), 1.0, atol=1e-12), "a reflection's blocks are ±1 diagonals"
    signs = np.round(signs)
    signs.setflags(write=False)
    return signs


def _l_max_of(n: int, where: str) -> int:
    l_max = math.isqrt(n) - 1
    if n_coeffs(l_max) != n or n == 0:
        raise UsageError(f"{where}: coefficient count must be (l_max+1)**2, got {n}")
    return l_max


# ----------------------------------------------------------------------------------------------
# Rotation: the public API
# ----------------------------------------------------------------------------------------------
def rotation_matrices(r, l_max: int) -> list:
    """Per-band rotation blocks B_l(R), l = 0..l_max.

    ``c' = B_l c_l`` per band rotates coefficients, giving the lighting ``f'(ω) = f(R⁻¹ω)``:
    what Mitsuba's ``envmap`` shows with ``to_world = R``.  Exact to float64 rounding.

    Parameters
    ----------
    r : array_like
        One rotation (3, 3) or n rotations (n, 3, 3); n rotations run in one Dr.Jit kernel.
    l_max : int
        Highest band, in [0, 32].

    Returns
    -------
    list of numpy.ndarray
        Block l is (2l+1, 2l+1) for one R, (n, 2l+1, 2l+1) for n.

    Raises
    ------
    UsageError
        ``r`` is not a rotation (the message gives the deviation), or l_max is out of range.
    """
    l_max = check_l_max(l_max, "rotation_matrices()")
    return band_matrices(check_rotation(r, "rotation_matrices()"), l_max)


class Rotation:
    """A rotation of SH coefficients, as google/spherical-harmonics' ``Rotation``.

    ``Rotation(R).apply(c)`` rotates coefficient sets of any l_max; the band blocks are
    computed once per l_max and kept.

    Parameters
    ----------
    r : array_like
        A (3, 3) rotation matrix.

    Raises
    ------
    UsageError
        ``r`` is not a rotation.
    """

    def __init__(self, r):
        m = check_rotation(r, "Rotation()")
        if m.ndim != 2:
            raise UsageError(f"Rotation(): R must have shape (3, 3), got {m.shape}")
        self.matrix = m

    def blocks(self, l_max: int) -> list:
        """The per-band blocks up to ``l_max`` (:func:`band_matrices`).

        Parameters
        ----------
        l_max : int
            Highest band.

        Returns
        -------
        list of numpy.ndarray
            Block l is (2l+1, 2l+1).

        Raises
        ------
        UsageError
            l_max out of range.
        """
        return band_matrices(self.matrix, l_max)

    def apply(self, coeffs) -> np.ndarray:
        """Rotated coefficients: the lighting f(R⁻¹ω).

        Parameters
        ----------
        coeffs : array_like
            (N, ...) coefficients of any l_max.

        Returns
        -------
        numpy.ndarray
            (N, ...) float64.

        Raises
        ------
        UsageError
            A coefficient count that is not (l_max+1)².
        """
        return transform(coeffs, self.matrix)

    def inverse(self) -> "Rotation":
        """The inverse rotation.

        Returns
        -------
        Rotation
            R⁻¹ = Rᵀ.

        Raises
        ------
        None
            A rotation always has one.
        """
        return Rotation(self.matrix.T)

    def __matmul__(self, other: "Rotation") -> "Rotation":
        return Rotation(self.matrix @ other.matrix)

    def __repr__(self) -> str:
        return f"Rotation({np.array2string(self.matrix, precision=6)})"


def rotate_coeffs(coeffs, r) -> np.ndarray:
    """Rotate coefficient sets by R: the lighting ``f'(ω) = f(R⁻¹ω)``.

    Parameters
    ----------
    coeffs : array_like
        (N, ...) with one R, or (n, N, ...) with n rotations.
    r : array_like
        A (3, 3) rotation, or (n, 3, 3).

    Returns
    -------
    numpy.ndarray
        The rotated coefficients, float64, same shape.

    Raises
    ------
    UsageError
        ``r`` is not a rotation, or the coefficient count is not (l_max+1)².
    """
    c = np.asarray(coeffs, dtype=np.float64)
    m = np.asarray(r, dtype=np.float64)
    batched = m.ndim == 3
    l_max = _l_max_of(c.shape[1] if batched else c.shape[0], "rotate_coeffs()")
    return apply(rotation_matrices(m, l_max), c)

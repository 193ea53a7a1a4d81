"""Dominant lights: compact bright sources as directional lights, and SH of the rest.

Nine SH terms cannot follow a sun: its irradiance is a clamped cosine, whose bands fall only
like Â_l [1], so a low-order fit rings and goes negative.  Engines already pair a directional
light with SH ambient; Sloan [2, "Extracting a directional light"] fits one to given SH.  shbake
instead takes the light out of the map itself, exactly, and projects the rest:

1. **Peaks**: the texel of highest luminance (Rec.709) of the map still to explain, and up to
   ``PEAKS - 1`` more, each the brightest texel farther than ``MAX_RADIUS`` from the ones
   before.  Each is scored (2-4) and the best scoring one is the candidate: a map's lamps often
   peak within a few percent of each other (clipped or saturated sources), so which texel is
   hottest is a matter of noise and of the layout's resampling, not of which lamp matters.
2. **Caps** around each peak, of radii r_k = ``R0`` · 1.3^k texel pitches up to ``MAX_RADIUS``.  The
   *fill* is the per-channel median radiance of the ring r ≤ angle < 1.3 r + 2 pitches around
   the cap (the sky the light sits in); the *removed radiance* is ΔL = max(L - fill, 0) on the
   cap's texels, so the residual L - ΔL never exceeds the map.
3. **The light as a directional light**: E⊥ = ∫ ΔL dω per channel (its irradiance at normal
   incidence), direction s = the first moment ∫ ΔL ω dω of its luminance, normalized (band 1
   of ΔL's projection).  Its irradiance is E⊥ max(0, n·s), whose SH are Â_l E⊥ Y_lm(s).
4. **The predicted error** of E = (SH of the residual to l_max) + (the lights) against the
   map's E, from bands to l_high as the diagnostics do (Parseval,
   :func:`shbake.diagnostics.split_error`):
   ``err_lm = Â_l (L_lm - [l <= l_max] L^res_lm - Σ_k E⊥_k Y_lm(s_k))``, RMS over the sphere
   relative to mean E, in luminance.  Each cap is scored with ΔL's projection by the texel
   rule (centres × solid angles), the kept one with its exact projection.
5. **Only where it helps**: the radius with the lowest predicted error wins, and the light is
   kept only if it removes at least ``MIN_GAIN`` of the plain error (the error with no light):
   err_new <= err_now - MIN_GAIN · err_plain.  Then the residual's peaks are scored again, up
   to the count asked for (``auto``: up to ``MAX_LIGHTS``).  So a map without a dominant
   compact light keeps none, and a room lit by several lamps keeps each lamp that matters.
6. **Exact**: each kept light's ΔL image is projected by the model's own exact rule; the
   residual's coefficients are the map's minus the lights' (the projection is linear), so
   light + residual = map exactly, in the image and in the coefficients.

References
----------
[1] R. Ramamoorthi, P. Hanrahan. An Efficient Representation for Irradiance Environment Maps.
    SIGGRAPH 2001 (Â_l; the clamped cosine's bands).
[2] P.-P. Sloan. Stupid Spherical Harmonics (SH) Tricks. GDC 2008.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from .color import luminance, luminance_coeffs
from .diagnostics import split_error
from .errors import UsageError
from .reconstruct import basis_matrix

#: The first cap's radius in texel pitches at the peak, the growth per step, the largest cap.
R0 = 1.5
GROWTH = 1.3
MAX_RADIUS = math.radians(20.0)
#: A light is kept only if it removes at least this share of the plain predicted error of E (a
#: gain below 5 % of it is not worth a light in an engine).
MIN_GAIN = 0.05
#: How many separate peaks are scored for each light (module docstring, 1).
PEAKS = 4
#: The rule, as the diagnostics record it.
RULE = ("kept where it removes at least 5% of the plain predicted error of E (shbake.lights)")
#: ``lights="auto"`` tries up to this many lights.
MAX_LIGHTS = 8
#: The forms ``lights=`` / ``--lights`` take.
CHOICES = "a count 0..8, or auto"


@dataclasses.dataclass(frozen=True)
class Light:
    """A directional light taken out of a map.

    Parameters
    ----------
    direction : array_like
        (3,) unit vector towards the light, in the SH's frame.
    irradiance : array_like
        (3,) E⊥ (RGB): the irradiance at normal incidence, ∫ ΔL dω of the removed radiance.
    solid_angle : float
        The solid angle of the texels it was taken from (sr).
    texels : int
        How many texels gave radiance to it.
    radius_deg : float
        The cap's angular radius (degrees, as in the JSON and the report).
    """

    direction: np.ndarray
    irradiance: np.ndarray
    solid_angle: float = 0.0
    texels: int = 0
    radius_deg: float = 0.0

    def __post_init__(self):
        d = np.array(self.direction, dtype=np.float64).reshape(3)
        e = np.array(self.irradiance, dtype=np.float64).reshape(3)
        assert abs(np.linalg.norm(d) - 1.0) < 1e-9, d
        for a in (d, e):
            a.setflags(write=False)
        object.__setattr__(self, "direction", d)
        object.__setattr__(self, "irradiance", e)

    def irradiance_at(self, normals: np.ndarray) -> np.ndarray:
        """The light's irradiance E⊥ max(0, n·s) on surfaces of unit normal n.

        Parameters
        ----------
        normals : array_like
            Unit normals (..., 3), in the SH's frame.

        Returns
        -------
        numpy.ndarray
            (..., 3) RGB irradiance, the units of the map's radiance times sr.

        Raises
        ------
        None
            Pure arithmetic.
        """
        return np.maximum(np.asarray(normals) @ self.direction, 0.0)[..., None] * self.irradiance

    def coeffs(self, l_max: int) -> np.ndarray:
        """The radiance SH of the light as a delta, E⊥ Y_lm(s); its E_lm are Â_l times these.

        Parameters
        ----------
        l_max : int
            The highest band.

        Returns
        -------
        numpy.ndarray
            ((l_max + 1)², 3) float64, index l(l+1)+m.

        Raises
        ------
        None
            Pure arithmetic.
        """
        return _basis_row(tuple(self.direction), l_max)[:, None] * self.irradiance[None]

    def transformed(self, m: np.ndarray) -> "Light":
        """The light with its direction mapped by an orthogonal matrix (a rotation or a mirror).

        Parameters
        ----------
        m : array_like
            (3, 3) orthogonal matrix.

        Returns
        -------
        Light
            A copy with direction ``m @ direction``.

        Raises
        ------
        None
            Pure arithmetic.
        """
        return dataclasses.replace(self, direction=m @ self.direction)

    def to_dict(self) -> dict:
        """The JSON form (``"lights"`` rows of :mod:`shbake.jsonio`).

        Returns
        -------
        dict
            direction, irradiance (RGB E⊥), solid_angle (sr), texels, radius_deg.

        Raises
        ------
        None
            Pure data.
        """
        return {"direction": [float(v) for v in self.direction],
                "irradiance": [float(v) for v in self.irradiance],
                "solid_angle": float(self.solid_angle), "texels": int(self.texels),
                "radius_deg": float(self.radius_deg)}


@functools.lru_cache(maxsize=64)
def _basis_row(direction: tuple, l_max: int) -> np.ndarray:
    """Y_lm(direction) to l_max, read-only: a kept light's, which every later score re-uses."""
    row = basis_matrix(np.array([direction]), l_max)[0]
    row.setflags(write=False)
    return row


def irradiance_of(lights, normals: np.ndarray) -> np.ndarray:
    """Σ_k E⊥_k max(0, n·s_k) at unit normals (..., 3) → (..., 3) (zeros without lights)."""
    out = np.zeros(np.shape(normals)[:-1] + (3,))
    for light in lights:
        out += light.irradiance_at(normals)
    return out


def parse_count(value, where: str = "bake(): lights") -> int | str:
    """0..MAX_LIGHTS or "auto" (``--sun`` is 1)."""
    if isinstance(value, str) and value.strip().lower() == "auto":
        return "auto"
    try:
        n = int(value) if not isinstance(value, bool) and float(value) == int(float(value)) else None
    except (TypeError, ValueError):
        n = None
    if n is None or not 0 <= n <= MAX_LIGHTS:
        raise UsageError(f"{where} must be {CHOICES}, got {value!r}")
    return n


def _direction(coeffs: np.ndarray) -> np.ndarray | None:
    """The unit first moment of the luminance of radiance SH (bands 0..1), or None if zero.

    Y_1m(d) is linear in d: Y_1(d) = Bᵀ d with B[a] = Y_1(e_a), so L_1 = Bᵀ ∫ L ω dω."""
    b = basis_matrix(np.eye(3), 1)[:, 1:4]  # [axis, m]
    moment = np.linalg.solve(b.T, luminance_coeffs(coeffs[1:4]))
    norm = float(np.linalg.norm(moment))
    return moment / norm if norm > 0 else None


@dataclasses.dataclass
class Extraction:
    """What :func:`extract` found: the kept lights, the residual map, the coefficients of the
    lights' removed radiance (exact, to l_high) and how many rounds were tried (each scores up
    to :data:`PEAKS` peaks)."""

    lights: list
    residual: object
    light_coeffs: np.ndarray
    tried: int


def _candidates(env, work: np.ndarray, high: np.ndarray, light_coeffs: np.ndarray, lights,
                l_max: int):
    """Score the caps around each of up to :data:`PEAKS` separate peaks of ``work``'s
    luminance (the brightest texel, then the brightest farther than :data:`MAX_RADIUS` from
    every peak before it, ...); the best as (error, light, its texels' flat indices, the fill)
    or None when the map has no positive peak."""
    lum = luminance(work.reshape(-1, 3)).astype(np.float64)
    best = None
    for _ in range(PEAKS):
        peak = int(np.argmax(lum))
        if not lum[peak] > 0:
            break
        found, near = _score(env, work, peak, high, light_coeffs, lights, l_max)
        lum[near] = -np.inf
        lum[peak] = -np.inf  # a texel of no solid angle (outside an angular map's circle)
        if found is not None and (best is None or found[0] < best[0]):
            best = found
    return best


def _score(env, work: np.ndarray, peak: int, high: np.ndarray, light_coeffs: np.ndarray,
           lights, l_max: int):
    """The best cap around texel ``peak`` (module docstring, 2-4) as (error, light, its texels'
    flat indices, the fill), or None when no cap removes any radiance; and the flat indices of
    the texels within :data:`MAX_RADIUS` of the peak."""
    flat = work.reshape(-1, 3)
    s0, omega = env.texel(peak)
    pitch = math.sqrt(omega)
    outer = MAX_RADIUS * GROWTH + 2 * pitch
    index, d, ang, om = env.texels_near(s0, outer)
    l_high = math.isqrt(len(high)) - 1
    radii = []
    r = R0 * pitch
    while r <= MAX_RADIUS:
        radii.append(r)
        r *= GROWTH
    if not radii:
        radii = [MAX_RADIUS]
    inside_max = int(np.searchsorted(ang, radii[-1], side="right"))
    near = index[: int(np.searchsorted(ang, MAX_RADIUS, side="right"))]
    basis = basis_matrix(d[:inside_max], l_high)  # (T, N), nearest first
    values = flat[index].astype(np.float64)
    best = None
    for r in radii:
        inside = int(np.searchsorted(ang, r, side="right"))
        ring_end = int(np.searchsorted(ang, GROWTH * r + 2 * pitch, side="left"))
        if inside == 0 or ring_end <= inside:
            continue
        fill = np.median(values[inside:ring_end], axis=0).astype(np.float32).astype(np.float64)
        delta = np.maximum(values[:inside] - fill, 0.0)
        if not delta.any():
            continue
        c = basis[:inside].T @ (delta * om[:inside, None])
        s = _direction(c)
        if s is None:
            continue
        light = Light(direction=s, irradiance=2 * math.sqrt(math.pi) * c[0],
                      solid_angle=float(om[:inside].sum()), texels=int(np.count_nonzero(
                          delta.any(axis=1))), radius_deg=math.degrees(r))
        err = split_error(high, light_coeffs + c, lights + [light], l_max)
        if err is not None and (best is None or err < best[0]):
            best = (err, light, index[:inside], fill)
    return best, near


def extract(env, high: np.ndarray, l_max: int, count) -> Extraction:
    """Take up to ``count`` compact lights out of ``env`` (module docstring).

    Parameters
    ----------
    env : shbake.layouts.Environment
        The decoded map (any layout).
    high : numpy.ndarray
        Its exact radiance coefficients to l_high (N_high, 3).
    l_max : int
        The order the SH part is kept to.
    count : int or "auto"
        The most lights to take (:func:`parse_count`).

    Returns
    -------
    Extraction
        The lights kept, the residual environment and the lights' exact coefficients.

    Raises
    ------
    UsageError
        A bad count.
    """
    count = parse_count(count)
    limit = MAX_LIGHTS if count == "auto" else count
    light_coeffs = np.zeros_like(high)
    without = split_error(high, light_coeffs, [], l_max)
    current, lights, tried = without, [], 0
    work = env.image
    while len(lights) < limit and current is not None and current > 0:
        tried += 1
        found = _candidates(env, work, high, light_coeffs, lights, l_max)
        if found is None or found[0] > current - MIN_GAIN * without:
            break
        _, approx, index, fill = found
        if work is env.image:
            work = env.image.copy()
        before = work.reshape(-1, 3)[index]
        after = np.minimum(before, fill.astype(np.float32))  # = L - max(L - fill, 0), exactly
        work.reshape(-1, 3)[index] = after
        # the removed radiance, a difference of two float32 values kept in float64 (the cube and
        # angular rules project it in float64; the lat-long kernel sums in float32, ~1e-7)
        light_image = np.zeros(env.image.shape, np.float64)
        light_image.reshape(-1, 3)[index] = before.astype(np.float64) - after
        exact = dataclasses.replace(env, image=light_image).project(math.isqrt(len(high)) - 1)
        s = _direction(exact)
        assert s is not None, "a light with positive radiance has a first moment"
        light = dataclasses.replace(approx, direction=s, irradiance=2 * math.sqrt(math.pi) * exact[0])
        lights.append(light)
        light_coeffs = light_coeffs + exact
        current = split_error(high, light_coeffs, lights, l_max)
    residual = dataclasses.replace(env, image=work)
    return Extraction(lights=lights, residual=residual, light_coeffs=light_coeffs, tried=tried)

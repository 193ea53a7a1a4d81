"""Lighting fitted from images of known geometry: linear least squares in SH.

The image of a scene is linear in its lighting.  With the environment written as SH, every pixel
p of every image, in every channel c, is

    I_c(p) = F_c(p) + Σ_k a_kc B_kc(p)                                                     (1)

where B_k is the scene rendered lit by Y_k alone (the environment Y_k, every other emitter
off), and F the scene rendered with a black environment (what its other emitters add; zero, and
not rendered, when it has none).  Y_k takes negative values and no emitter can, so B_k is
rendered by one of two routes (``fit(basis=)``):

* **batched** (the default when the scene's integrator is Mitsuba's ``path``):
  :mod:`shbake.fitbasis` traces the scene's paths as that integrator does and, where a path
  leaves the scene, adds its throughput times Y_k of its direction for every k at once: one
  render per pass gives all N images, signed, with Y_k exact (M below is the identity).  It is
  Sloan, Kautz and Snyder's transfer vector [7] per pixel.
* **maps** (any integrator): Y_k at the texel centres of a lat-long map (:data:`BASIS_HEIGHT`
  rows); its positive part max(0, Y_k) and its negative part max(0, -Y_k) are rendered through
  the scene's own integrator as two environments and subtracted, B_k = R(Y_k⁺) - R(Y_k⁻).
  Mitsuba's envmap interpolates its texels bilinearly, a linear operation, so the difference is
  exactly the scene under the interpolated signed map: nothing is clamped.  That interpolated
  map is not exactly Y_k; its exact SH coefficients (the projection of
  :func:`shbake.project.project_latlong`, which integrates the lighting Mitsuba's envmap
  defines) are the rows of M (N × N, ≈ the identity).

The fitted lighting is L = Mᵀ a, with covariance Mᵀ Cov(a) M.

**The fit** [1, §1.1; 2], per channel, over the pixels of the mask.  Plain least squares,
â = (ĀᵀĀ)⁻¹Āᵀy with Ā the basis renders' mean (the design matrix, P pixels × N) and y = I - F,
is biased: Ā holds the basis renders' own noise, and noise in the regressors pulls every
coefficient toward 0 (attenuation, [6, §1.1]), by up to tens of percent along a direction the
views barely see (the environment a floor hides).  shbake removes it to first order by
corrected least squares [6, §2.2], with the noise's covariance measured by the ``passes``
independent basis renders A_q (q = 1..Q)::

    â = (ĀᵀĀ - S + λΓ)⁻¹ (Āᵀy + λΓ a₀),    S = Σ_p Σ_q (A_qp - Ā_p)(A_qp - Ā_p)ᵀ / (Q(Q-1))  (2')

(S is unbiased for E[(Ā - A)ᵀ(Ā - A)], so ĀᵀĀ - S is unbiased for the noiseless AᵀA: it equals
the mean of A_qᵀA_q' over pairs of different passes), with Tikhonov regularisation [3] toward
the prior a₀ when ``regularize`` = λ' > 0: λ = λ' · tr(ĀᵀĀ) / N (λ' is relative to the mean
diagonal of the data term, so it does not depend on the images' units), Γ = I; toward a flat
sky (no ``prior``) Γ = diag(0, 1, ..., 1) and a₀ = 0: every coefficient but L00 is pulled
toward 0 and L00 is the data's (a flat sky of the data's own mean).  A direction
whose corrected signal ĀᵀĀ - S keeps less than :data:`MU_MIN` of its observed ĀᵀĀ (the
generalized eigenvalue μ of the pair: the share of what the basis shows along it that is not
its noise) is not solved: there the noise would be amplified over 1/MU_MIN times; the solution
is the least-norm one in that direction (as a pseudo-inverse gives), and ``Fit.noise_limited``
counts them per channel.

**Its covariance** is the sandwich [4] (White's heteroskedasticity-consistent estimator, HC1)
of the estimating equation of (2'), whose score per pixel is
ψ_p = Ā_p r_p + Σ_q (A_qp - Ā_p)(A_qp - Ā_p)ᵀ â / (Q(Q-1)), r = y - Āâ: it holds the images'
noise and the basis renders' (both are in r; every pixel's samples are independent of every
other pixel's), whatever their size per pixel::

    Cov(â) = G⁻¹ (Σ_p ψ_p ψ_pᵀ) G⁻¹ · P / (P - N),    G = ĀᵀĀ - S + λΓ                     (3')

(P pixels; channels are fitted independently, and their cross-covariance is not given.)

**Why not weighted.**  The images' own noise is not known (a photograph's least of all), and
weights made from the basis renders' spread are wrong twice over: a weight made from a pixel's
own passes correlates with its own basis values (a Monte-Carlo estimate that came out low tends
to have a low spread), which biased L00 by about one standard error (mean z-score -1.2 over 20
seeds, the 95% intervals covering 88.9%), and under a map with more than l_max bands (any real
one) the weights decide how the bands above l_max alias into the fit: weights 1/σ² of the
batched basis, which follow E² over a sphere under a low sun, put 1.7% of |E00| into the
irradiance coefficients, against 0.15% unweighted.  Ordinary least squares with the sandwich
covariance is unbiased and its intervals stay right.

**What the views constrain**: the singular values s_i of the unweighted design matrix (mean over
the channels), relative to the largest.  A diffuse object seen from every side has
s_min/s_max = Â_2/Â_0 = 1/4 at l_max 2 (Ramamoorthi–Hanrahan [5], eq. (8)): the transfer itself.
A right singular vector whose relative singular value is below ``rcond`` (default
:data:`RCOND`, 2.5x below that; a sphere seen from one side only has 0.04) is a direction in
coefficient space the images do not constrain; each is reported with the coefficients (l, m)
that make up at least :data:`SHARE` of it (v_k² >= SHARE).  At l_max >= 3 a diffuse object
never constrains the odd bands (Â_l = 0).  The singular values are those of the noiseless
design, estimated without the basis noise's bias (:func:`corrected_gram`; noise would raise the
small ones: a floor's hidden direction, 0.015, read 0.05 from a 64-spp basis).

**The albedo up to one scale** (``free_scale=True``, :mod:`shbake.fitscale`): every albedo
parameter of the scene times one unknown s > 0.  With the path integrator's finite max_depth
D every B_k and F is a polynomial of degree <= D - 1 in s, rendered at s = 0 .. D - 1 with the
same seeds and interpolated; ŝ minimises the profile residual of eq. (2') over s, and the
covariance of (a, s) is the sandwich of the system with s's column.  Where the images cannot
tell the albedo's scale from the lighting's (one bounce, the environment hidden) s = 1 is kept
and said so.

**Residual** per image: sqrt(mean over its masked pixels and channels of (I - F - Σ L B)²) /
mean of I there.

References
----------
[1] Å. Björck. Numerical Methods for Least Squares Problems. SIAM 1996, §1.1 (the problem and
    the covariance of its estimate).
[2] C. L. Lawson, R. J. Hanson. Solving Least Squares Problems. SIAM 1995, ch. 25 (§5:
    regularisation toward a prior).
[3] A. N. Tikhonov, V. Y. Arsenin. Solutions of Ill-Posed Problems. Winston 1977.
[4] H. White. A Heteroskedasticity-Consistent Covariance Matrix Estimator and a Direct Test for
    Heteroskedasticity. Econometrica 48(4), 1980, eq. (3); J. G. MacKinnon, H. White, J.
    Econometrics 29, 1985 (the P/(P-N) factor, "HC1").
[5] R. Ramamoorthi, P. Hanrahan. An Efficient Representation for Irradiance Environment Maps.
    SIGGRAPH 2001, eqs. (7)-(8) (E_lm = Â_l L_lm; Â_0 = π, Â_1 = 2π/3, Â_2 = π/4, Â_odd>1 = 0).
[6] W. A. Fuller. Measurement Error Models. Wiley 1987, §1.1 (attenuation) and §2.2 (the
    estimator corrected by a known or estimated error covariance).
[7] P.-P. Sloan, J. Kautz, J. Snyder. Precomputed Radiance Transfer for Real-Time Rendering in
    Dynamic, Low-Frequency Lighting Environments. SIGGRAPH 2002, §4-5.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import tempfile
import types
import warnings

import numpy as np

from . import backend, fitbasis, fitscale, fitsheet, png
from .atomic import reason, write_text
from .basis import sh_eval_np
from .conventions import check_l_max, latlong_directions, n_coeffs, sh_lm
from .errors import InputError, OutputError, UsageError
from .exr import write_exr
from .fitbasis import VIEW_STRIDE, view_seed
from .fitlsq import MU_MIN, Solution, corrected_gram, generalized_inverse, solve  # noqa: F401
from .fitscene import scene_source
from .imagediff import mask_from_image
from .images import read_image
from .jsonio import jsonable, read_json, to_dict
from .lights import Light
from .project import project_latlong
from .provenance import Source
from .render import _not_lit_by, check_seed, load_file
from .result import SH
from .settings import check_pixels

#: Rows of the lat-long basis maps (2:1).  Y_k for l <= FIT_L_MAX is smooth at this size: the
#: interpolated maps' coefficients M differ from the identity by 1.1e-3 at l_max 2 and 1.3e-2 at
#: l_max 8 (measured; M is applied exactly, and what the interpolation adds above l_max is of
#: that order too).
BASIS_HEIGHT = 64
#: The largest ``regularize`` (λ', relative to the data term's mean diagonal): far beyond
#: any pull a fit can use, and below the overflow of λ' · tr(ĀᵀĀ).
REGULARIZE_MAX = 1e12
#: The highest l_max a fit renders the basis for: 2·(l_max+1)² renders of every view per pass.
FIT_L_MAX = 8
#: Default relative singular value below which a direction is unconstrained (module docstring).
RCOND = 0.1
#: A coefficient is named in an unconstrained direction v when v_k² >= SHARE.
SHARE = 0.1
#: How a fit renders its basis (``fit(basis=)``), and the default samples per pixel of each.
BASIS_ROUTES = ("auto", "batched", "maps")
SPP_BATCHED = 256
SPP_MAPS = 64
#: ``lights=1``: rows of the lobe maps, the lobe's width (radians), the coarse candidates,
#: and the finest ring angle of the direction search (degrees; :func:`fit_light`).
LOBE_HEIGHT = 256
LOBE_SIGMA = 0.015
LIGHT_CANDIDATES = 48
LIGHT_STEP_DEG = 0.5
#: The half-width (degrees) of the central differences of the light's column (eq. (5)).
LIGHT_DELTA_DEG = 1.0
#: Gauss-Newton steps on the light's direction after the search (:func:`fit_light`).
LIGHT_NEWTON_STEPS = 3
#: The JSON key of the fit's own record in the coefficient file.
FIT_KEY = "fit"
#: A pixel of a display-referred image (8- or 16-bit PNG, JPEG) is saturated, and not fitted,
#: when any channel decodes to at least this linear value: in an 8-bit file exactly the
#: channels stored as 255 (254 decodes to 0.991), in a 16-bit one the top 0.13% of its codes.
#: A clipped pixel only says its radiance is at least 1.0, which the linear model cannot use.
SATURATED = 254 / 255


class NoSunWarning(UserWarning):
    """``fit(lights=1)`` found no sun in the images (a negative E⊥): the result is the SH
    alone."""


@dataclasses.dataclass(frozen=True)
class Unconstrained:
    """A direction in coefficient space the images do not constrain: its singular value relative
    to the largest, the unit vector (N,) and the (l, m) of its components with v_k² >= SHARE."""

    relative_singular_value: float
    direction: tuple
    coefficients: tuple

    def to_dict(self) -> dict:
        return {"relative_singular_value": self.relative_singular_value,
                "direction": list(self.direction),
                "coefficients": [list(lm) for lm in self.coefficients]}


@dataclasses.dataclass(frozen=True, eq=False)
class Refit:
    """One image and its refit render, the prediction F + Σ_k a_k B_k of eq. (1) under the
    fitted lighting (the light's column too with ``lights=1``), which is exact by linearity:
    no render beyond the fit's own.  ``image``: the image as fitted (linear, (H, W, 3)
    float32); ``render``: (H, W, 3) float32, 0 where not fitted; ``fitted``: (H, W) bool,
    the pixels fitted (the mask, the basis renders' reach, not saturated).  The residual is
    ``image - render`` there."""

    name: str
    image: np.ndarray
    render: np.ndarray
    fitted: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class Fit:
    """The fitted lighting and what the fit knows about it (module docstring).

    ``sh``: the coefficients (``std_error`` = √diag of the covariance); ``covariance``: (3, N, N)
    of the radiance coefficients per channel, eq. (3) mapped through M (the irradiance
    coefficients' is diag(Â) C diag(Â)); ``residual``: per image, the relative RMS of eq. (1);
    ``pixels``: per image, the pixels fitted; ``singular_values``: relative, largest first;
    ``unconstrained``: :class:`Unconstrained` directions below ``rcond``; ``regularize`` (λ') and
    ``prior`` (what it pulls toward, or None); ``saturated``: per image, the pixels the fit
    left out as saturated (:data:`SATURATED`; 0 for a linear image) of those it would
    otherwise fit; ``linearisation``: per image, how its values became linear radiance;
    ``light_std_error``, ``light_direction_std_deg``: per light, E⊥'s RGB standard errors and
    its direction's (:func:`fit_light`, eq. (5));
    ``noise_limited``: per channel, the directions not solved because the basis renders' noise
    hides them (eq. (2'), :data:`MU_MIN`; 0 unless ``spp`` is too low for what the views see);
    ``scale``: with ``free_scale``, the :class:`shbake.fitscale.Scale` (ŝ, its standard error,
    or why it is not constrained; None otherwise); ``refit``: per image, its :class:`Refit` (the refit render; not in :meth:`to_dict`: the
    coefficient file does not hold images; :func:`write_sheet` draws them)."""

    sh: SH
    covariance: np.ndarray
    residual: tuple
    pixels: tuple
    singular_values: tuple
    unconstrained: tuple
    rcond: float
    regularize: float = 0.0
    prior: str | None = None
    images: tuple = ()
    spp: int = 0
    passes: int = 0
    seed: int = 0
    saturated: tuple = ()
    linearisation: tuple = ()
    light_std_error: tuple = ()
    light_step_deg: float = 0.0
    light_direction_std_deg: tuple = ()
    noise_limited: tuple = (0, 0, 0)
    scale: object = None
    refit: tuple = ()

    def to_dict(self) -> dict:
        """The ``fit`` object of the coefficient file (docs/conventions.md)."""
        extra = {}
        if self.light_std_error:
            extra = {"light_std_error": [list(v) for v in self.light_std_error],
                     "light_step_deg": self.light_step_deg,
                     "light_direction_std_deg": list(self.light_direction_std_deg)}
        if self.scale is not None:
            extra["albedo_scale"] = self.scale.to_dict()
        return jsonable({**extra,
            "covariance": self.covariance,
            "covariance_of": "radiance coefficients, per channel (R, G, B), each N x N",
            "residual_rel_rmse": list(self.residual),
            "pixels": list(self.pixels),
            "singular_values": list(self.singular_values),
            "rcond": self.rcond,
            "unconstrained": [u.to_dict() for u in self.unconstrained],
            "regularize": self.regularize,
            "prior": self.prior,
            "images": list(self.images),
            "spp": self.spp, "passes": self.passes, "seed": self.seed,
            "saturated": list(self.saturated),
            "linearisation": list(self.linearisation),
            "noise_limited": list(self.noise_limited),
        })


def basis_maps(l_max: int, height: int = BASIS_HEIGHT) -> np.ndarray:
    """Y_k at the texel centres of a height × 2·height lat-long map: (N, H, W) float64."""
    d = latlong_directions(2 * height, height)
    return np.moveaxis(sh_eval_np(d, l_max), -1, 0)


def check_fit(l_max: int, spp, passes: int, regularize: float, rcond: float) -> None:
    """Refuse settings :func:`fit` cannot use, before any work (``spp`` None: its default,
    checked once the route is known)."""
    check_l_max(l_max, "fit()")
    if l_max > FIT_L_MAX:
        raise UsageError(f"fit(): l_max={l_max} is over {FIT_L_MAX}: the basis holds "
                         f"(l_max+1)^2 images of every view per pass")
    for name, v in (("spp", spp), ("passes", passes)):
        if v is None and name == "spp":
            continue
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise UsageError(f"fit(): {name}={v!r} must be an integer")
    if passes < 2:
        raise UsageError(f"fit(): passes={passes} must be at least 2 (the passes measure the "
                         f"noise)")
    if spp is not None and (spp < passes or spp % passes):
        raise UsageError(f"fit(): spp={spp} must be a multiple of passes={passes}")
    for name, v, lo, hi in (("regularize", regularize, 0.0, REGULARIZE_MAX),
                            ("rcond", rcond, 0.0, 1.0)):
        if not isinstance(v, (int, float, np.floating)) or isinstance(v, bool) \
                or not math.isfinite(v) or v < lo or (v >= hi if name == "rcond" else v > hi):
            raise UsageError(f"fit(): {name}={v!r} must be a number in [{lo:g}, {hi:g}"
                             f"{')' if name == 'rcond' else ']'}")


def check_samples(pix, spp: int, passes: int) -> None:
    """Refuse a pass whose one render would take more samples than Mitsuba launches at once
    (2^32 lanes: it splits larger ones into passes it cannot make whole)."""
    per = spp // passes
    most = max(px.shape[0] * px.shape[1] for px in pix)
    if most * per >= 1 << 32:
        raise UsageError(f"fit(): spp={spp} in passes={passes} gives {per} samples per pixel "
                         f"of a {most}-pixel view per render, over the 2^32 samples Mitsuba "
                         f"launches at once: give fewer spp or more passes")


def _read_images(images, mask):
    """The images' (H, W, 3) float64 pixels and their masks (None: every pixel)."""
    if isinstance(images, (str, os.PathLike, np.ndarray)):
        images = [images]
    if isinstance(images, (bytes, dict)) or not hasattr(images, "__iter__"):
        raise UsageError(f"fit(): images={images!r:.60} must be a sequence of image files or "
                         f"(H, W, 3) arrays, one per sensor")
    images = list(images)
    if not images:
        raise UsageError("fit(): images= is empty: give one image per sensor of the scene")
    out, names, clipped, lin = [], [], [], []
    for i, img in enumerate(images):
        if isinstance(img, (str, os.PathLike)):
            names.append(os.fspath(img))
            read = read_image(img)
            note = png.preview_note(img) if read.source.format == "png" else None
            if note is not None:
                k = note.rsplit("k = ", 1)[-1]
                raise InputError(f"{os.fspath(img)}: a preview shbake wrote (tone-mapped, "
                                 f"exposure k = {k}): its pixels are that picture, not the "
                                 f"radiance; fit the EXR it was made from")
            px = read.pixels
            clipped.append(_saturated(px) if read.source.dynamic_range is not None else None)
            lin.append((_linearisation(read.source), read.source.dynamic_range))
        else:
            clipped.append(None)
            lin.append(("linear: the array as given", None))
            names.append(f"images[{i}]")
            arr = np.asarray(img)
            if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
                raise InputError(f"images[{i}]: an image array must hold real numbers (linear "
                                 f"radiance), not {arr.dtype}")
            px = arr.astype(np.float64)
            if px.ndim != 3 or px.shape[-1] not in (3, 4):
                raise InputError(f"images[{i}]: an image must have shape (H, W, 3), got "
                                 f"{px.shape}")
        px = np.asarray(px, dtype=np.float64)[..., :3]
        bad = ~np.isfinite(px)
        if bad.any():
            raise InputError(f"{names[-1]}: {int(bad.any(-1).sum())} pixel(s) are NaN or "
                             f"infinite")
        out.append(px)
    return out, _read_masks(mask, out, names), names, clipped, lin


def _saturated(px: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels of a display-referred image with a channel >= SATURATED."""
    return (px >= SATURATED).any(axis=-1)


def _linearisation(source) -> str:
    """How an image file's values became linear radiance (the fit's ``linearisation``)."""
    if source.dynamic_range is None:
        return f"linear: {source.format} values as stored"
    bits = {"uint8": "8-bit ", "uint16": "16-bit "}.get(source.pixel_type or "", "")
    return (f"sRGB to linear: {bits}{(source.format or '').upper()} decoded by Mitsuba's sRGB "
            f"curve as shbake.read_image reads any PNG or JPEG; pixels with a channel >= "
            f"254/255 after decoding left out as saturated; dynamic range {source.dynamic_range}")


def _read_masks(mask, pix, names):
    """Per image, its (H, W) bool mask or None.  ``mask``: one mask for every image, or a
    sequence of one per image; a mask is a 2-D array or an image file whose pixels with
    luminance > 0.5 count (as ``shbake diff --mask``)."""
    if mask is None:
        return [None] * len(pix)
    if isinstance(mask, np.ndarray) and mask.ndim not in (2, 3):
        raise InputError(f"mask=: an array of shape {mask.shape}; a mask is an (H, W) array "
                         f"of booleans (or a sequence of them, one per image)")
    single = isinstance(mask, (str, os.PathLike)) or (isinstance(mask, np.ndarray)
                                                      and mask.ndim == 2)
    masks = [mask] * len(pix) if single else list(mask)
    if len(masks) == 1 and len(pix) > 1:
        masks = masks * len(pix)
    if len(masks) != len(pix):
        raise UsageError(f"fit(): mask= has {len(masks)} mask(s) for {len(pix)} image(s): give "
                         f"one for every image, or one per image")
    out = []
    for i, (m, px) in enumerate(zip(masks, pix)):
        label = f"mask[{i}]"
        if isinstance(m, (str, os.PathLike)):
            label = os.fspath(m)
            m = mask_from_image(read_image(m).pixels)
        m = np.asarray(m)
        if m.shape != px.shape[:2]:
            raise InputError(f"{label}: shape {m.shape} (H, W) is not that of {names[i]} "
                             f"{px.shape[:2]} (H, W)")
        if m.dtype != np.bool_ and not (m.dtype.kind in "iuf" and np.isin(m, (0, 1)).all()):
            raise InputError(f"{label}: a mask array holds booleans (or 0 and 1), not "
                             f"{m.dtype} values such as {m.flat[0].item()!r}")
        out.append(np.asarray(m, dtype=bool))
    return out


def _render(mi, scene_path, image: np.ndarray, sensors: int, spp: int, seeds):
    """The scene lit by ``image`` (H, W, 3): every sensor in ``spp`` samples, once per seed in
    ``seeds``; (passes, sensors) list of (H, W, C) float64 renders.  ``scene_path``: an XML
    scene's path, or a :class:`shbake.fitscene.GltfScene`, which loads itself."""
    sc = _load_lit(scene_path, image) if isinstance(scene_path, str) else \
        scene_path.load(image, spp)
    return sc, [[_rgb(mi.render(sc, sensor=s, spp=spp, seed=view_seed(seed, s)), scene_path)
                 for s in range(sensors)] for seed in seeds]


def _load_lit(scene_path: str, image: np.ndarray):
    """The XML scene loaded with ``image`` as its ``$envmap`` (a temporary EXR), refused when
    that map would not light it."""
    with tempfile.TemporaryDirectory(prefix="shbake-fit-") as tmp:
        env = os.path.join(tmp, os.path.basename(tmp) + ".exr")
        try:
            write_exr(env, image.astype(np.float32), compression="NO")
        except OutputError as e:
            raise OutputError(f"cannot write the map Mitsuba reads into the temporary folder "
                              f"{os.path.dirname(tmp)} ({reason(e)}); free space there or set "
                              f"TMPDIR to another folder") from None
        said = {env: "$envmap", tmp: "$envmap's folder", os.path.basename(env): "$envmap"}
        sc = load_file(scene_path, replace=said, envmap=env)
    what = _not_lit_by(sc.environment(), os.path.basename(env))
    if what:
        raise InputError(f"{scene_path}: the scene {what}, so the fitted environment would not "
                         f"light it; fit puts each basis map into an envmap emitter whose "
                         f"filename is $envmap")
    return sc


def _basis_route(basis: str, sc, scene) -> str:
    """``basis`` ("auto", "batched" or "maps") as the route taken for the loaded scene ``sc``:
    "batched" (:mod:`shbake.fitbasis`: one render gives every basis image) needs Mitsuba's
    ``path`` integrator, no BSDF with a null component (``mask``, ``thindielectric``: the
    batched paths disagree with Mitsuba's there, measured 11% on a half-opaque mask), and no
    area emitter under ``hide_emitters`` (where the camera sees one, Mitsuba 3.9.1's pixels
    behind it are not the batch's: measured 0.57 of 0.8 darker), which "auto" takes when the
    scene has them."""
    if basis == "maps":
        return basis
    kind = sc.integrator().class_name() if sc.integrator() is not None else None
    null = _null_bsdf(sc)
    hidden_area = (kind == "PathIntegrator" and bool(sc.integrator().hide_emitters)
                   and any(e.class_name() == "AreaLight" for e in sc.emitters()))
    if kind == "PathIntegrator" and null is None and not hidden_area:
        return "batched"
    if basis == "batched":
        why = (f"the scene's integrator is {kind or 'missing'}; basis='batched' traces "
               f"Mitsuba's path integrator, so it needs <integrator type=\"path\">"
               if kind != "PathIntegrator" else
               f"the scene has a {null}, whose null component basis='batched' does not "
               f"trace as Mitsuba does" if null is not None else
               "the scene has an area emitter under hide_emitters, which basis='batched' "
               "does not hide as Mitsuba does where the camera sees it")
        raise InputError(f"{scene}: {why}; basis='maps' renders the basis through the scene's "
                         f"own integrator")
    return "maps"


def _null_bsdf(sc) -> str | None:
    """The class of the first BSDF of ``sc`` with a null (pass-through) component, or None."""
    mi = backend.mitsuba()
    for shape in sc.shapes():
        bsdf = shape.bsdf()
        if bsdf is not None and mi.has_flag(bsdf.flags(), mi.BSDFFlags.Null):
            return bsdf.class_name()
    return None


def _rgb(img, scene) -> np.ndarray:
    """A render as (H, W, C) float64, refused unless its channels are RGB or RGBA (an
    integrator such as ``aov`` gives others, which the fit cannot read as radiance)."""
    out = np.array(img, dtype=np.float64)
    if out.ndim != 3 or out.shape[-1] not in (3, 4):
        raise InputError(f"{scene}: the scene's integrator gives "
                         f"{out.shape[-1] if out.ndim == 3 else 1} channel(s) per pixel, not "
                         f"RGB or RGBA: fit needs radiance, as the path integrator renders it")
    return out


def _lighting(m_coeffs, a, cov_a) -> tuple:
    """The radiance coefficients L = Mᵀ a (N, 3), their covariance Mᵀ Cov(a) M (3, N, N) and
    standard errors (N, 3), from the basis maps' weights ``a`` and their covariance ``cov_a``."""
    cov = np.einsum("ki,ckl,lj->cij", m_coeffs, cov_a, m_coeffs)
    return m_coeffs.T @ a, cov, np.sqrt(np.maximum(0.0, np.einsum("cii->ic", cov)))


def _residuals(y, pred, image, view, views: int) -> tuple:
    """Per image, the RMS of y - pred over its fitted pixels relative to the mean of the image
    there (NaN for an image with none): ``view`` (P,) says each fitted pixel's image."""
    out = []
    for i in range(views):
        sel = view == i
        if not sel.any():
            out.append(float("nan"))
            continue
        err = float(np.sqrt(np.mean((y[sel] - pred[sel]) ** 2)))
        out.append(err / max(float(np.abs(image[sel]).mean()), 1e-300))
    return tuple(out)


def _weak(sv_rel, vt, rcond) -> tuple:
    """The :class:`Unconstrained` directions: right singular vectors below ``rcond``."""
    out = []
    for s, v in zip(sv_rel, vt):
        if s >= rcond:
            continue
        v = v * (1.0 if v[np.argmax(np.abs(v))] > 0 else -1.0)  # a fixed sign: largest > 0
        named = tuple(sh_lm(int(k)) for k in np.argsort(-v ** 2) if v[k] ** 2 >= SHARE)
        out.append(Unconstrained(float(s), tuple(float(x) for x in v), named))
    return tuple(out)


@backend.serialized
def fit(scene, images, l_max: int = 2, mask=None, spp: int | None = None, passes: int = 4,
        seed: int = 0,
        regularize: float = 0.0, prior=None, rcond: float = RCOND,
        mask_saturated: bool = True, lights: int = 0, basis: str = "auto", max_depth=None,
        free_scale: bool = False) -> Fit:
    """Fit the environment lighting of ``scene`` to ``images`` of it (module docstring).

    Parameters
    ----------
    scene : str or os.PathLike
        A Mitsuba scene XML whose environment is an envmap emitter reading ``$envmap`` (as
        :mod:`shbake.compare`'s scenes), with one sensor per image, in order; or a glTF 2.0
        file (``.gltf``, ``.glb``; told by content) whose perspective cameras, in the node
        traversal order, are the sensors, each of its image's size (:mod:`shbake.fitscene`).
        Its geometry, materials and other emitters are known; its environment is the unknown.
    images : sequence of str, os.PathLike or array_like
        The images (any registered format, or (H, W, 3) arrays), one per sensor, each of its
        sensor's film size (a glTF camera's aspectRatio, when given, its width / height within
        1%); linear radiance, as Mitsuba renders, or a display-referred 8- or
        16-bit sRGB PNG or JPEG (a photograph), decoded to linear as :func:`read_image`
        decodes it, whose saturated pixels are left out (``mask_saturated``).
    l_max : int
        The SH order fitted, in [0, FIT_L_MAX].
    mask : array_like, str, os.PathLike or a sequence of them, optional
        The pixels to fit: one mask for every image, or one per image; an (H, W) boolean
        array, or an image file whose pixels with luminance > 0.5 count (as ``shbake diff
        --mask``).  Default: every pixel some basis render reaches; it always narrows that.
    spp : int, optional
        Samples per pixel of every basis render, a multiple of ``passes``; default
        :data:`SPP_BATCHED` with the batched basis, :data:`SPP_MAPS` with the maps.
    passes : int
        Independent passes of the basis (the noise estimate), >= 2.
    seed : int
        Seed of the first basis render; the renders take consecutive seeds.
    regularize : float
        λ' >= 0 of eq. (2): Tikhonov regularisation toward ``prior`` (0: none).
    prior : str, os.PathLike, SH or None
        With ``regularize``: a coefficient file (or SH) to pull toward; None: a flat sky
        (every coefficient but L_00 toward 0, L_00 left free).
    rcond : float
        Relative singular value below which a direction is reported unconstrained.
    mask_saturated : bool
        Leave out the pixels of a PNG or JPEG image with a channel >= :data:`SATURATED` after
        decoding (a clipped value is only a lower bound); counted in ``Fit.saturated``.
    lights : int
        0, or 1: fit a directional light (a sun) alongside the SH (:func:`fit_light`); it is
        the result's ``sh.lights``.  Not with ``regularize``.
    basis : str
        How the basis images B_k are rendered: "batched" (:mod:`shbake.fitbasis`: one render
        per pass gives every B_k, traced as Mitsuba's ``path`` integrator traces, with Y_k
        evaluated where each path leaves the scene), "maps" (Y_k's positive and negative
        parts as envmaps through the scene's own integrator, 2N - 1 renders per pass), or
        "auto": "batched" when the scene's integrator is ``path``, else "maps".
    max_depth : int, optional
        A glTF scene's path integrator ``max_depth`` (default
        :data:`shbake.gltfscene.DEFAULT_MAX_DEPTH`); not with an XML scene (its own
        ``<integrator>`` decides).
    free_scale : bool
        The scene's albedos are known up to one global factor s (:mod:`shbake.fitscale`):
        fit s too where the images constrain it (``Fit.scale``; the coefficients are for ŝ
        times the albedos as given), else keep s = 1 and say why (the coefficients then
        carry the unknown factor: the lighting is L / s for albedos s times those given).
        Needs the batched basis with max_depth <= 5; not with ``lights`` or ``regularize``.

    Returns
    -------
    Fit
        The coefficients, their covariance, the residuals and the singular values.

    Raises
    ------
    UsageError
        Bad settings, or a number of images that is not the scene's number of sensors
        (cameras), ``max_depth`` with an XML scene, ``free_scale`` with ``lights``,
        ``regularize`` or ``basis='maps'``.
    InputError
        A missing or unreadable image, one not of its sensor's size (of its glTF camera's
        aspectRatio), a bad mask, a scene Mitsuba cannot load or whose environment is not its
        ``$envmap``, a glTF scene without a perspective camera or with an orthographic one,
        fewer pixels than coefficients; with ``free_scale``, a scene without albedo
        parameters, not traced by the path integrator, or of unbounded or over 5 max_depth.
    """
    check_fit(l_max, spp, passes, regularize, rcond)
    if basis not in BASIS_ROUTES:
        raise UsageError(f"fit(): basis={basis!r} must be one of "
                         f"{', '.join(repr(b) for b in BASIS_ROUTES)}")
    if not isinstance(mask_saturated, (bool, np.bool_)):
        raise UsageError(f"fit(): mask_saturated={mask_saturated!r} must be True or False")
    if isinstance(lights, bool) or lights not in (0, 1):
        raise UsageError(f"fit(): lights={lights!r} must be 0 or 1 (one directional light)")
    if lights and regularize > 0:
        raise UsageError("fit(): lights=1 is not fitted with regularize= (the light is not "
                         "pulled toward a prior)")
    if prior is not None and not regularize > 0:
        raise UsageError("fit(): prior= is used only with regularize= > 0 (the pull toward it)")
    if not isinstance(free_scale, (bool, np.bool_)):
        raise UsageError(f"fit(): free_scale={free_scale!r} must be True or False")
    if free_scale:
        fitscale.check_args(lights, basis, regularize)
    n = n_coeffs(l_max)
    seed = check_seed(seed, 1, "fit()")
    if not isinstance(scene, (str, os.PathLike)) or isinstance(os.fspath(scene), bytes):
        raise UsageError(f"fit(): scene={scene!r:.60} must be the path of a Mitsuba XML or "
                         f"glTF file")
    if prior is not None and not isinstance(prior, (SH, str, os.PathLike)):
        raise UsageError(f"fit(): prior={prior!r:.60} must be a coefficient file or an SH")
    pix, masks, names, clipped, lin = _read_images(images, mask)
    scene = os.fspath(scene)
    source = scene_source(scene, pix, names, max_depth)  # an XML scene: its path
    prior_sh = None
    if regularize > 0 and prior is not None:
        prior_sh = prior if isinstance(prior, SH) else read_json(prior)
        if not np.isfinite(prior_sh.radiance).all():
            raise InputError("fit(): prior= holds non-finite (NaN or infinite) coefficients")
    mi = backend.mitsuba()
    ys = basis_maps(l_max)
    h, w = ys.shape[1:]
    # the geometry once, with a black environment: sensors, film sizes, and F of eq. (1)
    sc, _ = _render(mi, source, np.zeros((h, w, 3)), 0, spp or SPP_MAPS, [])
    sensors = sc.sensors()
    if len(sensors) != len(pix):
        raise UsageError(f"{scene}: the scene has {len(sensors)} sensor(s) and images= has "
                         f"{len(pix)}: give one image per sensor, in order")
    if sc.integrator() is None:
        raise InputError(f"{scene}: the scene has no <integrator>; fit renders through it: "
                         f"<integrator type=\"path\"> (max_depth 2 for direct light)")
    soft = sorted({s.film().rfilter().class_name() for s in sensors} - {"BoxFilter"})
    if soft:
        warnings.warn(f"{scene}: a sensor's film has a {soft[0]}, which spreads each sample "
                      f"over neighbouring pixels: their noise is then correlated and the "
                      f"standard errors come out too small; <rfilter type=\"box\"/> keeps "
                      f"pixels independent", stacklevel=2)
    for i, (s, px) in enumerate(zip(sensors, pix)):
        fw, fh = (int(v) for v in s.film().size())
        cw, ch = (int(v) for v in s.film().crop_size())
        if (cw, ch) != (fw, fh):
            raise InputError(f"{scene}: sensor {i}'s film has a crop window ({cw}x{ch} of "
                             f"{fw}x{fh}); fit takes whole films: leave out crop_width and "
                             f"crop_height")
        if px.shape[:2] != (fh, fw):
            raise InputError(f"{names[i]}: {px.shape[1]}x{px.shape[0]} is not the size of the "
                             f"scene's sensor {i} ({fw}x{fh})")
    route = _basis_route(basis, sc, scene)
    if spp is None:
        spp = SPP_BATCHED if route == "batched" else SPP_MAPS
        check_fit(l_max, spp, passes, regularize, rcond)
    check_samples(pix, spp, passes)
    parts = [(k, sign) for k in range(n) for sign in (1.0, -1.0) if (sign * ys[k] > 0).any()]
    fixed = len(sc.emitters()) > 1  # other emitters than the environment: render F
    if free_scale:
        depth, settings = fitscale.depth_of(sc, route, scene)
        albedo = fitscale.Albedo(mi, sc, scene)
        nodes = fitscale.nodes_of(depth)
    lone = {k for k, _ in parts if sum(1 for j, _ in parts if j == k) == 1}
    # the maps route subtracts F from a lone part (Y_00's) with F rendered again: the F in
    # y = I - F must not share its noise with a regressor (a bias eq. (2') does not hold)
    count = ((1 if route == "batched" else len(parts) + (fixed and bool(lone))) + fixed) * passes
    if count + (1 + passes) * bool(lights) > VIEW_STRIDE:
        raise UsageError(f"fit(): passes={passes} takes {count} renders per view, over "
                         f"{VIEW_STRIDE}: give fewer passes")
    check_seed(seed, (len(pix) - 1) * VIEW_STRIDE + count + (1 + passes) * bool(lights),
               "fit()")
    held = count * (n if route == "batched" else 1) * (len(nodes) if free_scale else 1)
    # the light's renders: the candidates, rings of 6 at about 6 halvings, and each Gauss-
    # Newton step's refit and 4 derivative columns in every pass (fit_light)
    light_renders = (LIGHT_CANDIDATES + 6 * 6 + 5 * passes * (LIGHT_NEWTON_STEPS + 2)) * lights
    check_pixels(sum(px.shape[0] * px.shape[1] for px in pix) * (held + light_renders),
                 f"fit(): {count} renders of {len(pix)} view(s)"
                 + (f" with {n} basis images each" if route == "batched" else "")
                 + (f" at {len(nodes)} albedo scales" if free_scale else "")
                 + (f" and about {light_renders} for the light" if lights else ""))
    per = spp // passes
    seeds = iter(range(seed, seed + count))

    def renders(image):
        _, r = _render(mi, source, image, len(pix), per, [next(seeds) for _ in range(passes)])
        return r  # [pass][view] (H, W, C)

    # basis_q[q, k, pixel, c] over the concatenated pixels of every view
    def flat(r):
        return np.stack([np.concatenate([v[..., :3].reshape(-1, 3) for v in q]) for q in r])

    total = sum(px.shape[0] * px.shape[1] for px in pix)
    if free_scale:  # the same seeds as below, at every node of the scale polynomial
        f_seeds = [next(seeds) for _ in range(passes)] if fixed else []
        bnodes, fnodes = fitscale.render_nodes(
            mi, sc, albedo, nodes, len(pix), l_max, per, f_seeds,
            [next(seeds) for _ in range(passes)], fitbasis.make_integrator(sc, l_max, scene),
            scene)
        w1 = fitscale.lagrange(nodes, 1.0)[0]
        f_passes, basis_q = fitscale.at(fnodes, w1), fitscale.at(bnodes, w1)
    else:
        f_passes = flat(renders(np.zeros((h, w, 3)))) if fixed else np.zeros((passes, total, 3))
        basis_q = np.zeros((passes, n, total, 3))
    if free_scale:
        m_coeffs = np.eye(n)
    elif route == "batched":
        integrator = fitbasis.make_integrator(sc, l_max, scene)
        for q in range(passes):
            at = next(seeds)  # every view at its own seed (view_seed)
            basis_q[q] = np.concatenate(
                [fitbasis.render_basis_view(sc, l_max, per, view_seed(at, i),
                                            sensor=i, integrator=integrator,
                                            name=scene).reshape(n, -1, 3)
                 for i in range(len(pix))], axis=1)
        m_coeffs = np.eye(n)  # Y_k itself at every escape direction: no map to interpolate
    else:
        f_lone = flat(renders(np.zeros((h, w, 3)))) if fixed and lone else f_passes
        for k, sign in parts:
            r = renders(np.repeat(np.maximum(0.0, sign * ys[k])[..., None], 3, -1))
            # every render holds F too: R(Y⁺) - R(Y⁻) cancels it, a lone positive part does
            # not, and takes its own renders of F
            basis_q[:, k] += sign * (flat(r) - (f_lone if k in lone else f_passes))
        m_coeffs = project_latlong(np.repeat(ys[..., None], 3, -1).astype(np.float32),
                                   l_max)[:, :, 0]
        # (N maps, N coefficients): the exact SH of what the interpolated basis map k is

    y_all = np.concatenate([px.reshape(-1, 3) for px in pix])
    view_of = np.concatenate([np.full(px.shape[0] * px.shape[1], i) for i, px in enumerate(pix)])
    keep = np.abs(basis_q).sum(axis=(0, 1, 3)) > 0  # pixels some basis render reaches
    if masks[0] is not None:
        keep &= np.concatenate([m.reshape(-1) for m in masks])
    clip_all = np.concatenate([np.zeros(px.shape[:2], bool).reshape(-1) if c is None or not
                               mask_saturated else c.reshape(-1) for c, px in zip(clipped, pix)])
    saturated = tuple(int((clip_all & keep)[view_of == i].sum()) for i in range(len(pix)))
    keep &= ~clip_all
    if keep.sum() <= n:
        sat = f", {sum(saturated)} of them left out as saturated" if sum(saturated) else ""
        raise InputError(f"{scene}: the images have {int(keep.sum())} pixel(s) that the scene's "
                         f"geometry and mask leave to fit{sat}, fewer than the {n} "
                         f"coefficients + 1")
    for i, name in enumerate(names):
        if not keep[view_of == i].any():
            warnings.warn(f"{name}: no pixel of this image is fitted (the mask, saturation or "
                          f"the geometry leaves none): it adds nothing to the fit",
                          stacklevel=3)
    bq, fq = basis_q[:, :, keep], f_passes[:, keep]
    b_mean = bq.mean(axis=0)  # (N, P, 3)
    y = (y_all - f_passes.mean(axis=0))[keep]  # (P, 3)
    p = int(keep.sum())
    scale = None
    if free_scale:
        bnodes, fnodes = bnodes[:, :, :, keep], fnodes[:, :, keep]
        one_bounce = depth == 2 and settings["hide_emitters"] and not fixed
        scale, s_fit = fitscale.fit_scale(solve, bnodes, fnodes, y_all[keep], nodes,
                                          albedo.keys, one_bounce)
        if scale.value is not None:  # the basis and F at ŝ (all pixels: the refit renders)
            ws = fitscale.lagrange(nodes, s_fit)[0]
            bq, fq = fitscale.at(bnodes, ws), fitscale.at(fnodes, ws)
            b_mean = bq.mean(axis=0)
            y = y_all[keep] - fq.mean(axis=0)
            f_passes = f_passes.copy()
            f_passes[:, keep] = fq

    a_hat = np.zeros((n, 3))
    cov_a = np.zeros((3, n, n))
    weak_noise = []
    for c in range(3):
        target, lam, gamma = None, 0.0, None
        if regularize > 0:
            if prior_sh is not None:
                target = np.linalg.solve(m_coeffs.T, _prior_coeffs(prior_sh, l_max)[:, c])
            else:  # a flat sky: every coefficient but L00 pulled toward 0, L00 left free (its
                target = np.zeros(n)  # value is the data's, not a prior's)
                gamma = np.ones(n)
                gamma[0] = 0.0
            lam = regularize
        sol = solve(bq[:, :, :, c], y[:, c], lam, target, gamma)
        a_hat[:, c], cov_a[c] = sol.a, sol.cov
        weak_noise.append(sol.dropped)
    if scale is not None and scale.value is not None:  # the joint covariance of (a, s)
        joint = fitscale.covariance(bnodes, fnodes, y_all[keep], nodes, scale.value, a_hat)
        cov_a = np.stack([joint[c * n:(c + 1) * n, c * n:(c + 1) * n] for c in range(3)])
        scale = dataclasses.replace(scale, std_error=float(math.sqrt(max(joint[-1, -1], 0.0))))
    radiance, cov, se = _lighting(m_coeffs, a_hat, cov_a)
    pred = np.einsum("kc,kpc->pc", a_hat, b_mean)
    resid = _residuals(y, pred, y_all[keep], view_of[keep], len(pix))
    ev, vecs = np.linalg.eigh(corrected_gram(bq.mean(axis=3)))  # grey: the channels' mean
    order = np.argsort(-ev)
    sv = np.sqrt(np.maximum(ev[order], 0.0))
    vt = vecs[:, order].T
    rel = sv / sv[0] if sv[0] > 0 else np.zeros_like(sv)
    # directions in a (the basis maps' weights); L = Mᵀ a with M ≈ I, so they are L's too
    weak = _weak(rel, vt, rcond)
    pixels = tuple(int((view_of[keep] == i).sum()) for i in range(len(pix)))
    prior_name = None
    if regularize > 0:
        prior_name = ("flat sky (L_00 left free)" if prior_sh is None else
                      (os.fspath(prior) if isinstance(prior, (str, os.PathLike))
                       else "given coefficients"))
    found, light_se, light_dir = (), (), ()
    if lights:
        got = fit_light(mi, source, len(pix), per, passes, seed + count, keep, view_of, y,
                        y_all, b_mean, bq, fq, m_coeffs)
        if got is not None:  # None: no sun (warned), the SH fit stands
            light, se_light, radiance, cov, se, resid, weak_noise, pred, dir_cov = got
            found = (light,)
            light_se = (tuple(float(v) for v in se_light),)
            light_dir = (math.degrees(math.sqrt(max(0.0, float(
                np.linalg.eigvalsh(dir_cov).max())))),)
    notes = [note for _, note in lin if note is not None]
    source = Source(scene=scene, spp=spp, seed=seed,
                    projection=f"least-squares fit to {len(pix)} image(s) (shbake.fit)",
                    dynamic_range=notes[0] if notes else None)
    sh = SH(radiance=radiance, source=source, std_error=se, lights=found)
    return Fit(sh=sh, covariance=cov, residual=resid, pixels=pixels,
               singular_values=tuple(float(v) for v in rel), unconstrained=weak,
               rcond=float(rcond), regularize=float(regularize), prior=prior_name,
               images=tuple(names), spp=spp, passes=passes, seed=seed, saturated=saturated,
               linearisation=tuple(text if mask_saturated else text.replace(
                   "left out as saturated", "kept (mask_saturated=False)") for text, _ in lin),
               light_std_error=light_se, light_step_deg=LIGHT_STEP_DEG if found else 0.0,
               light_direction_std_deg=light_dir,
               noise_limited=tuple(weak_noise), scale=scale,
               refit=_refits(pix, names, keep, f_passes.mean(axis=0), pred))


def _refits(pix, names, keep, f_mean, pred) -> tuple:
    """Per image, its :class:`Refit`: F (``f_mean``, every pixel of every image, concatenated)
    plus the fitted model's prediction ``pred`` of I - F over the ``keep`` pixels."""
    total = np.zeros((len(keep), 3))
    total[keep] = f_mean[keep] + pred
    out, at = [], 0
    for name, px in zip(names, pix):
        h, w = px.shape[:2]
        sel = slice(at, at + h * w)
        out.append(Refit(name=name, image=px.astype(np.float32),
                         render=total[sel].reshape(h, w, 3).astype(np.float32),
                         fitted=keep[sel].reshape(h, w).copy()))
        at += h * w
    return tuple(out)


def fibonacci_directions(count: int) -> np.ndarray:
    """``count`` unit vectors of the Fibonacci (golden-angle) spiral, nearly evenly spread over
    the sphere: (count, 3)."""
    i = np.arange(count) + 0.5
    y = 1 - 2 * i / count
    r = np.sqrt(1 - y * y)
    phi = math.pi * (3 - math.sqrt(5)) * i
    return np.stack([r * np.cos(phi), y, r * np.sin(phi)], -1)


def lobe_map(direction, height: int = LOBE_HEIGHT, sigma: float = LOBE_SIGMA) -> np.ndarray:
    """A narrow Gaussian lobe exp((d·s - 1)/σ²) toward ``direction``, grey, scaled so that the
    radiance Mitsuba's envmap interpolates from it integrates to 1 over the sphere (E⊥ = 1,
    from its exact projection): (height, 2·height, 3) float64."""
    d = latlong_directions(2 * height, height)
    s = np.asarray(direction, float) / np.linalg.norm(direction)
    g = np.repeat(np.exp((d @ s - 1.0) / sigma ** 2)[..., None], 3, -1)
    total = float(project_latlong(g.astype(np.float32), 0)[0, 0]) * math.sqrt(4 * math.pi)
    return g / total


def _ring(center: np.ndarray, angle: float, count: int = 6) -> np.ndarray:
    """``count`` unit vectors at ``angle`` (radians) around ``center``, evenly in azimuth."""
    helper = np.array([1.0, 0, 0]) if abs(center[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(center, helper)
    u /= np.linalg.norm(u)
    v = np.cross(center, u)
    az = 2 * math.pi * np.arange(count) / count
    return (math.cos(angle) * center[None] + math.sin(angle)
            * (np.cos(az)[:, None] * u[None] + np.sin(az)[:, None] * v[None]))


def _light_scores(a_sh: np.ndarray, y: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """The residual sum of squares of y on [SH basis, candidate column] (E⊥ >= 0), per
    candidate, summed over the channels each relative to |y_c|²: a_sh (N, P, 3), y (P, 3),
    cols (K, P, 3) → (K,)."""
    out = np.zeros(len(cols))
    for c in range(3):
        q, _ = np.linalg.qr(a_sh[:, :, c].T)
        r0 = y[:, c] - q @ (q.T @ y[:, c])
        b = cols[:, :, c]
        bb = b - (b @ q) @ q.T
        num = bb @ r0
        den = np.maximum(np.einsum("kp,kp->k", bb, bb), 1e-300)
        gain = np.where(num > 0, num * num / den, 0.0)
        out += (r0 @ r0 - gain) / max(float(y[:, c] @ y[:, c]), 1e-300)
    return out


def fit_light(mi, scene, views: int, per: int, passes: int, seed: int, keep, view_of, y, y_all,
              b_mean, bq, fq, m_coeffs):
    """One directional light alongside the SH (``fit(lights=1)``).

    For a fixed direction s the images are linear in the light's E⊥, so the light is one more
    column of the design matrix: the scene rendered under a narrow lobe toward s
    (:func:`lobe_map`, σ = :data:`LOBE_SIGMA`, E⊥ = 1; its irradiance on a surface differs from
    a delta's by O(σ²) ≈ 1e-4).  The direction is searched: each of :data:`LIGHT_CANDIDATES`
    Fibonacci directions is rendered once (``per`` spp, all at the same seed, so the
    candidates' scores share their noise) and scored by the residual of [SH + that column]
    (:func:`_light_scores`); then a ring of 6 directions at half the spacing around the best,
    the ring's angle halving down to :data:`LIGHT_STEP_DEG`.  The best direction is rendered in
    ``passes`` passes and the whole model refitted as :func:`fit` does (eq. (2'), the
    sandwich covariance), the light's E⊥ its last coefficient per channel.

    Then the direction itself, below the search's step, with its uncertainty [1, §9.2 (Gauss-
    Newton); 4]: in the tangent plane at the best direction s (axes u, v of
    :func:`tangent_axes`) the light's column moves as C(s + θ_u u + θ_v v) ≈ C + θ_u ∂_u C +
    θ_v ∂_v C, the derivatives by central differences over ±:data:`LIGHT_DELTA_DEG` (rendered
    at the final passes' seeds), so every channel's image is, to first order,

        y_c ≈ Σ_k a_kc B_kc + E_c C_c + E_c (θ_u ∂_u C_c + θ_v ∂_v C_c)                    (5)

    one stacked linear problem in every channel's (a_c, E_c) and the shared (θ_u, θ_v).  Its
    Gauss-Newton steps (:data:`LIGHT_NEWTON_STEPS`; measured: 0.13-0.16°, then 0.005-0.03°,
    then < 0.004°) move s while each stays within two search steps, where the linearisation
    holds, and the model is refitted there; at the final s the sandwich covariance of (5),
    with each pixel's three channels one cluster (they share their samples), gives the 2 × 2
    covariance of (θ_u, θ_v): ``Fit.light_direction_std_deg`` is the square root of its larger
    eigenvalue, in degrees (the standard error along the worst-determined axis).

    Returns None when the best light's E⊥ is negative in a channel (no sun: warned as
    :class:`NoSunWarning`), else (Light, E⊥ standard errors (3,), radiance, covariance,
    std_error, residuals, the directions not solved per channel, the prediction (P, 3) of y:
    SH and light, the direction's covariance (2, 2) in radians²)."""

    def column(direction, seeds):
        _, r = _render(mi, scene, lobe_map(direction), views, per, seeds)
        return np.stack([np.concatenate([v[..., :3].reshape(-1, 3) for v in q])
                         for q in r])[:, keep] - fq.mean(axis=0)  # (passes, P, 3), F removed

    cands = fibonacci_directions(LIGHT_CANDIDATES)
    cols = np.stack([column(d, [seed])[0] for d in cands])
    scores = _light_scores(b_mean, y, cols)
    best, best_score = cands[int(np.argmin(scores))], float(scores.min())
    angle = math.acos(1 - 2 / LIGHT_CANDIDATES)  # about the candidates' spacing
    while angle > math.radians(LIGHT_STEP_DEG):
        angle /= 2
        ring = _ring(best, angle)
        sc = _light_scores(b_mean, y, np.stack([column(d, [seed])[0] for d in ring]))
        if sc.min() < best_score:
            best, best_score = ring[int(np.argmin(sc))], float(sc.min())
    final = list(range(seed + 1, seed + 1 + passes))
    n = b_mean.shape[0]
    p = y.shape[0]

    def refit(direction):
        lq = column(direction, final)
        full_q = np.concatenate([bq, lq[:, None]], axis=1)  # (passes, N+1, P, 3)
        sols = [solve(full_q[:, :, :, c], y[:, c]) for c in range(3)]
        return full_q, sols

    # the direction to below the search's step: one Gauss-Newton step in the tangent plane
    # (eq. (5)), from the light column's derivatives, then the whole model at the new direction
    def mean_column(d):
        return column(d, final).mean(axis=0)

    full_q, sols = refit(best)
    for _ in range(LIGHT_NEWTON_STEPS):
        a_now = np.stack([s.a for s in sols], 1)
        step, _ = _direction_step(best, a_now, full_q, y, mean_column)
        if np.linalg.norm(step) >= 2 * math.radians(LIGHT_STEP_DEG):
            break  # beyond the search's last ring the linearisation is not trusted
        best = best + step
        best /= np.linalg.norm(best)
        full_q, sols = refit(best)
    a_hat = np.stack([s.a for s in sols], 1)
    dropped = [s.dropped for s in sols]
    full = full_q.mean(axis=0)
    # the covariance of every channel's (a, E⊥) and the direction together (eq. (5)): the
    # direction's uncertainty is in E⊥'s and the SH's standard errors too
    _, joint = _direction_step(best, a_hat, full_q, y, mean_column)
    cov_a = np.stack([joint[c * (n + 1):(c + 1) * (n + 1), c * (n + 1):(c + 1) * (n + 1)]
                      for c in range(3)])
    dir_cov = joint[-2:, -2:]
    radiance, cov, se = _lighting(m_coeffs, a_hat[:n], cov_a[:, :n, :n])
    se_light = np.sqrt(np.maximum(0.0, cov_a[:, n, n]))
    pred = np.einsum("kc,kpc->pc", a_hat, full)
    resid = _residuals(y, pred, y_all[keep], view_of[keep], views)
    if (a_hat[n] < 0).any():
        warnings.warn(f"{scene}: no sun: the best directional light's fitted E_perp is "
                      f"negative ({', '.join(f'{v:.3g}' for v in a_hat[n])}, R, G, B, standard "
                      f"errors {', '.join(f'{v:.2g}' for v in se_light)}), so the result has no "
                      f"light: the SH alone", NoSunWarning, stacklevel=3)
        return None
    if (a_hat[n] < 2 * se_light).any():
        warnings.warn(f"{scene}: the fitted light's E_perp "
                      f"({', '.join(f'{v:.3g}' for v in a_hat[n])}, R, G, B) is within 2 "
                      f"standard errors ({', '.join(f'{v:.2g}' for v in se_light)}) of 0: the "
                      f"images may hold no sun", NoSunWarning, stacklevel=3)
    light = Light(direction=best / np.linalg.norm(best), irradiance=a_hat[n],
                  radius_deg=math.degrees(LOBE_SIGMA))
    return light, se_light, radiance, cov, se, resid, dropped, pred, dir_cov


def tangent_axes(center: np.ndarray) -> tuple:
    """Two unit vectors (u, v) orthogonal to ``center`` and to each other (u × v = center)."""
    helper = np.array([1.0, 0, 0]) if abs(center[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(center, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(center, u)


def _direction_step(center, a_hat, full_q, y, light_column):
    """Gauss-Newton on the light's direction, eq. (5) of :func:`fit_light` corrected for the
    basis renders' noise as eq. (2') is: the step (3,) in the tangent plane at ``center`` that
    the linearised model asks for, and the sandwich covariance of the stacked parameters
    (every channel's N SH weights and E⊥, then the two tangent angles in radians, along
    :func:`tangent_axes`), the pixel's three channels one cluster (they share their samples).

    ``a_hat`` (N+1, 3): the SH weights and E⊥ per channel at ``center``; ``full_q`` (Q, N+1,
    P, 3): the passes of the SH basis and of the light's column there; ``light_column(d)`` the
    light's mean column (P, 3) toward d (E⊥ = 1).  The derivative columns are central
    differences over ±:data:`LIGHT_DELTA_DEG` of mean columns; their own noise is not
    corrected (it enters through E⊥, which is well determined)."""
    q, n1, p, _ = full_q.shape
    n = n1 - 1
    u, v = tangent_axes(center)
    h = math.radians(LIGHT_DELTA_DEG)
    derivs = [(light_column(math.cos(h) * center + math.sin(h) * t)
               - light_column(math.cos(h) * center - math.sin(h) * t)) / (2 * math.sin(h))
              for t in (u, v)]  # (P, 3) per radian
    mean = full_q.mean(axis=0)  # (N+1, P, 3)
    dev = full_q - mean  # (Q, N+1, P, 3)
    k = 3 * n1 + 2
    x = np.zeros((p, 3, k))  # rows (pixel, channel), the stacked parameters of eq. (5)
    for c in range(3):
        x[:, c, c * n1:(c + 1) * n1] = mean[:, :, c].T
        for j, dcol in enumerate(derivs):
            x[:, c, 3 * n1 + j] = a_hat[n, c] * dcol[:, c]
    beta0 = np.concatenate([a_hat[:, c] for c in range(3)] + [np.zeros(2)])
    r = y - np.einsum("kc,kpc->pc", a_hat, mean)  # (P, 3) at the current parameters
    # eq. (2')'s S per channel on the (a_c, E_c) block: the passes' noise Gram of the columns
    s_mat = np.zeros((k, k))
    for c in range(3):
        blk = slice(c * n1, (c + 1) * n1)
        s_mat[blk, blk] = np.einsum("qkp,qjp->kj", dev[..., c], dev[..., c]) / (q * (q - 1))
    g = np.einsum("pci,pcj->ij", x, x) - s_mat
    gi = np.linalg.pinv(g, hermitian=True)
    step = gi @ (np.einsum("pci,pc->i", x, r) + s_mat @ beta0)
    beta = beta0 + step
    # the corrected score per pixel: its data term and its noise-correction term, summed over
    # the channels (one cluster)
    psi = np.einsum("pci,pc->pi", x, y - np.einsum("pci,i->pc", x, beta))
    for c in range(3):
        blk = slice(c * n1, (c + 1) * n1)
        psi[:, blk] += np.einsum("qkp,qp->pk", dev[..., c],
                                 np.einsum("qjp,j->qp", dev[..., c], beta[blk])) / (q * (q - 1))
    cov = gi @ (psi.T @ psi) @ gi * (p / max(p - k, 1))
    theta = step[-2:]
    return theta[0] * u + theta[1] * v, 0.5 * (cov + cov.T)


def _prior_coeffs(prior: SH, l_max: int) -> np.ndarray:
    """The prior's radiance coefficients to l_max (bands it lacks are 0)."""
    out = np.zeros((n_coeffs(l_max), 3))
    k = min(len(prior.radiance), len(out))
    out[:k] = prior.radiance[:k]
    return out


def fit_dict(result: Fit) -> dict:
    """The coefficient file of a fit: the ``shbake.sh/1`` object of ``result.sh`` (any reader
    of coefficient files reads it) plus its ``fit`` object (:meth:`Fit.to_dict`)."""
    out = to_dict(result.sh)
    out[FIT_KEY] = result.to_dict()
    return out


def write_fit(result: Fit, path) -> None:
    """Write :func:`fit_dict` as strict JSON, atomically.

    Raises
    ------
    OutputError
        The file cannot be written (nothing is left behind).
    """
    write_text(path, json.dumps(fit_dict(result), allow_nan=False, indent=1) + "\n")


def write_sheet(result: Fit, path) -> None:
    """Write the fit's sheet, a PNG for a person to look at: one row per image, input | refit
    render | signed residual (:mod:`shbake.fitsheet`), atomically.

    Raises
    ------
    UsageError
        ``result`` holds no refit renders (a Fit not made by :func:`fit`).
    OutputError
        The file cannot be written (nothing is left behind).
    """
    fitsheet.write(result, path)


class _Callable(types.ModuleType):
    """The module itself is callable: ``shbake.fit(...)`` is :func:`fit`."""

    def __call__(self, *args, **kwargs):
        return fit(*args, **kwargs)


sys.modules[__name__].__class__ = _Callable

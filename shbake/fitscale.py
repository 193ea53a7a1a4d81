"""The albedo known up to one global scale: ``shbake.fit(free_scale=True)``.

The model
---------
Every albedo parameter of the scene is multiplied by one unknown s > 0.  The parameters scaled
are those of ``mi.traverse(scene)`` whose last two key components are one of
:data:`ALBEDO_KEYS`: on Mitsuba 3.9.1 the ``diffuse`` BSDF's ``reflectance`` (``.value`` for an
``rgb``/``float``, ``.data`` for a ``bitmap``), the ``principled`` BSDF's ``base_color`` (the
material of every glTF scene: baseColorFactor × baseColorTexture) and the ``plastic`` and
``roughplastic`` BSDFs' ``diffuse_reflectance``; nested BSDFs (``twosided``, ``blendbsdf``,
``mask``) expose theirs under longer keys and are scaled too.  A ``specular_reflectance`` is
not an albedo and is not scaled.  Each surface bounce's BSDF value is affine in these (the
principled BSDF's tints are base_color divided by its luminance, unchanged by s; a plastic's
``nonlinear`` internal scattering is not affine, and is not supported), so a path with d surface
bounces contributes a polynomial of degree d in s.  Mitsuba's ``path`` integrator with
``max_depth`` D has at most D - 1 surface bounces: every basis image B_k(s) and the fixed
emitters' image F(s) is a polynomial of degree <= D - 1 in s.  They are rendered at the nodes
s = 0, 1, ..., D - 1 (the batched basis of :mod:`shbake.fitbasis`, and F with the scene's own
integrator), every node with the SAME seeds (common random numbers: a diffuse BSDF samples
its directions independently of its albedo, so every sample's path is the same at every node
and each sample's value is itself the polynomial; the interpolant is smooth in s), and B(s),
F(s) at any s are their Lagrange interpolants (:func:`lagrange`), exact for the expectation.
Russian roulette depends on the throughput, so with it the samples' paths differ between
nodes; the expectation is still the polynomial (only the noise changes), and from Mitsuba's
default ``rr_depth`` 5 on it never acts within D <= :data:`MAX_DEPTH`.  A plastic's sampling
weight between its lobes depends on its diffuse reflectance: there too only the noise changes.
s = 0 makes every surface black: B(0) is what the camera sees directly (the environment where
not hidden).  Unbounded depth, and D > :data:`MAX_DEPTH` (D renders of the basis per pass),
are refused.

Identifiability
---------------
With D = 2 (one bounce), the environment hidden and no fixed emitters, B(s) = s B(1): the
images fix only s·L and the scale is not constrained.  In general the fit linearises at s = 1
(the albedo as given) and the plain fit's coefficients a: the column of the image's Jacobian
with respect to log s is J = s (Σ_k a_k ∂B_k/∂s + ∂F/∂s).  Its part orthogonal to the span of
the B_k (the Schur complement of the noise-corrected Gram matrix of [B, J], as
:func:`shbake.fitlsq.corrected_gram` estimates the basis's) divided by |a| (log s measured as a
relative change of the lighting: J ≈ B a when the scale trades against the lighting's) and by
the design's largest singular value, is :attr:`Scale.relative_singular_value`, the largest over
the channels.  Below :data:`SCALE_RCOND` the scale is unconstrained: s = 1 is kept, the
coefficients are the plain fit's, and, since only s·L was measured, they carry the unknown
albedo factor (the lighting is L/s for albedo s times the given).  SCALE_RCOND is not the fit's
``rcond`` (0.1, for the SH directions): one bounce with the environment hidden gives exactly 0,
while a sphere on a floor (the second bounce, s²) gives 0.032-0.034 and a sphere with the sky in
its image's corners 0.079, and both fit s within their standard errors (3.5-4% and 2%).

Estimation
----------
When constrained, ŝ minimises the profile residual over log s in [log S_MIN, log S_MAX] (a
grid of :data:`GRID` points, then golden-section search): at every s the coefficients are
``shbake.fitlsq.solve``'s corrected least squares of eq. (2') on the interpolated basis, and the
residual is corrected as eq. (2') corrects the normal matrix::

    Q(s) = Σ_c [ |y_c - F̄_c(s) - B̄_c(s) â_c|² - â_cᵀ S_c(s) â_c - Σ_p V_Fc,p(s) ]

S_c(s) is S of eq. (2') computed from the interpolated passes B_q(s) = Σ_j w_j(s) B_qj, which
are Q independent unbiased estimates of B(s) (a pass's nodes share seeds, the passes do not),
so it is the noise of B̄(s) at that s exactly: it is not S(1) times a power of s, since each
node's noise is its own and the nodes' noises are correlated; V_F is the same for F̄.
Minimising the bracket over a gives exactly eq. (2'), so â(s) is ``solve``'s.  No renders are
needed: the polynomials are already rendered.  A minimum at an end of the range is reported as
not constrained.

The covariance of (a, s), all channels' a and the one s together, is the sandwich (HC1) of
the Gauss-Newton system with the extra column J_c = Σ_k a_kc ∂B_kc/∂s + ∂F_c/∂s: the bread is
the noise-corrected Gram matrix of [B̄_c, J̄_c] (J's passes from the passes' derivatives), the
score per pixel that of eq. (3') for a_c and Σ_c (J_c r_c + the derivative of Q's corrections)
for s.  ``Fit.covariance`` holds each channel's block (the coefficients' covariance includes
what s's uncertainty adds); ``Fit.scale_std_error`` is √ of s's.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import fitbasis
from .errors import InputError, UsageError
from .fitlsq import corrected_gram, generalized_inverse

#: Below this relative singular value of the scale's column the scale is unconstrained (module
#: docstring, Identifiability).
SCALE_RCOND = 0.01

#: The albedo parameters: a ``mi.traverse`` key whose last two components are one of these.
ALBEDO_KEYS = ("reflectance.value", "reflectance.data", "base_color.value", "base_color.data",
               "diffuse_reflectance.value", "diffuse_reflectance.data")
#: The deepest path integrator free_scale renders: max_depth D takes D renders per pass.
MAX_DEPTH = 5
#: The range searched for s, and the coarse grid's points over its log.
S_MIN, S_MAX = 0.05, 20.0
GRID = 41
#: Golden-section search ends when the bracket in log s is below this.
LOG_TOL = 1e-7
#: The reason the scale is unconstrained in the case the module docstring describes.
ONE_BOUNCE = "one bounce and the environment hidden"


@dataclasses.dataclass(frozen=True)
class Scale:
    """What the fit knows of the albedo's scale: ``value`` ŝ and ``std_error`` (None when
    unconstrained), ``relative_singular_value`` (module docstring), ``reason`` why it is not
    constrained (None when fitted), ``parameters`` the Mitsuba parameters scaled."""

    value: float | None
    std_error: float | None
    relative_singular_value: float
    reason: str | None
    parameters: tuple

    def to_dict(self) -> dict:
        return {"value": self.value, "std_error": self.std_error,
                "relative_singular_value": self.relative_singular_value,
                "reason": self.reason, "parameters": list(self.parameters)}


def albedo_keys(params) -> list:
    """The keys of ``params`` (``mi.traverse``) that are albedo parameters (:data:`ALBEDO_KEYS`)."""
    return [k for k in params.keys() if ".".join(k.split(".")[-2:]) in ALBEDO_KEYS]


class Albedo:
    """The scene's albedo parameters, settable to s times their values as loaded."""

    def __init__(self, mi, scene, name):
        self.params = mi.traverse(scene)
        self.keys = tuple(albedo_keys(self.params))
        if not self.keys:
            raise InputError(f"{name}: free_scale=True found no albedo parameter in the scene (a "
                             f"diffuse reflectance, principled base_color or plastic "
                             f"diffuse_reflectance) to scale")
        self.orig = {k: type(self.params[k])(self.params[k]) for k in self.keys}

    def set(self, s: float) -> None:
        for k in self.keys:
            self.params[k] = self.orig[k] * float(s)
        self.params.update()


def check_args(lights, basis, regularize) -> None:
    """free_scale's refusals that need no scene."""
    if lights:
        raise UsageError("fit(): free_scale=True is fitted without a light (lights=0): the "
                         "light's column would be a polynomial in the scale too")
    if basis == "maps":
        raise UsageError("fit(): free_scale=True needs basis='batched' (one render per node of the "
                         "scale polynomial), not basis='maps'")
    if regularize > 0:
        raise UsageError("fit(): free_scale=True is not fitted with regularize= (the prior would "
                         "pull the lighting, and so the scale)")


def depth_of(sc, route: str, name) -> tuple:
    """The loaded scene's path max_depth D and its integrator's settings
    (:func:`shbake.fitbasis.integrator_settings`), refused when free_scale cannot use them."""
    if route != "batched":
        raise InputError(f"{name}: free_scale=True needs the batched basis, so Mitsuba's path "
                         f"integrator (<integrator type=\"path\">)")
    settings = fitbasis.integrator_settings(sc, name)
    d = settings["max_depth"]
    if d < 0 or d > MAX_DEPTH:
        what = "unbounded (-1)" if d < 0 else str(d)
        hint = (f"; a glTF scene takes max_depth= (at most {MAX_DEPTH})"
                if str(name).lower().endswith((".gltf", ".glb")) else "")
        raise InputError(f"{name}: free_scale=True needs the path integrator's max_depth at most "
                         f"{MAX_DEPTH} (it renders the basis once per depth), not {what}{hint}")
    return d, settings


def nodes_of(depth: int) -> np.ndarray:
    """The scale nodes 0, 1, ..., D - 1 (just 1 for D <= 1: surfaces are never seen lit)."""
    return np.arange(depth, dtype=np.float64) if depth >= 2 else np.array([1.0])


def lagrange(nodes: np.ndarray, s: float) -> tuple:
    """The Lagrange weights w_j(s) and their derivatives w_j'(s) at ``s`` (exactly 0 and 1 at
    the nodes): f(s) = Σ_j w_j f(x_j) for a polynomial of degree < len(nodes)."""
    m = len(nodes)
    w, dw = np.ones(m), np.zeros(m)
    for j in range(m):
        others = [x for i, x in enumerate(nodes) if i != j]
        den = math.prod(nodes[j] - x for x in others)
        w[j] = math.prod(s - x for x in others) / den
        dw[j] = sum(math.prod(s - x for i2, x in enumerate(others) if i2 != i)
                    for i in range(len(others))) / den
    return w, dw


def at(nodes_values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Σ_j weights_j · nodes_values[j] (the node axis first)."""
    return np.tensordot(weights, nodes_values, axes=1)


def _noise(dev_a: np.ndarray, dev_b: np.ndarray) -> np.ndarray:
    """Σ_q dev_a[q] · dev_b[q] / (Q(Q-1)) per pixel: (Q, P) each -> (P,)."""
    q = dev_a.shape[0]
    return (dev_a * dev_b).sum(axis=0) / (q * (q - 1))


def profile(solve, bnodes, fnodes, y, nodes, s: float):
    """Q(s) of the module docstring and the per-channel solutions: ``bnodes`` (D, Q, N, P, 3),
    ``fnodes`` (D, Q, P, 3), ``y`` (P, 3) the images."""
    w, _ = lagrange(nodes, s)
    bq, fq = at(bnodes, w), at(fnodes, w)
    total, sols = 0.0, []
    for c in range(3):
        f_dev = fq[..., c] - fq[..., c].mean(axis=0)
        yc = y[:, c] - fq[..., c].mean(axis=0)
        sol = solve(bq[..., c], yc)
        b = bq[..., c]
        dev = b - b.mean(axis=0)
        r = yc - b.mean(axis=0).T @ sol.a
        e = np.einsum("qkp,k->qp", dev, sol.a)
        total += float(r @ r - _noise(e, e).sum() - _noise(f_dev, f_dev).sum())
        sols.append(sol)
    return total, sols


def _jacobian_passes(bnodes, fnodes, nodes, s, a):
    """Per channel (Q, P): J_q = Σ_k a_k ∂B_qk/∂s + ∂F_q/∂s, and the passes B_q(s), F_q(s)."""
    w, dw = lagrange(nodes, s)
    bq, fq = at(bnodes, w), at(fnodes, w)
    dbq, dfq = at(bnodes, dw), at(fnodes, dw)
    jq = np.einsum("qkpc,kc->qpc", dbq, a) + dfq
    return jq, bq, fq, dbq, dfq


def relative_singular_value(solve, bnodes, fnodes, y, nodes, s: float = 1.0) -> float:
    """The s column's part the basis does not span, relative (module docstring): the largest
    over the channels, at ``s`` with the plain fit's coefficients there."""
    _, sols = profile(solve, bnodes, fnodes, y, nodes, s)
    a = np.stack([sol.a for sol in sols], axis=-1)
    jq, bq, _, _, _ = _jacobian_passes(bnodes, fnodes, nodes, s, a)
    best = 0.0
    for c in range(3):
        norm = float(np.linalg.norm(a[:, c]))
        if norm == 0:
            continue
        aug = np.concatenate([bq[..., c], (s / norm) * jq[:, None, :, c]], axis=1)
        g = corrected_gram(aug)  # (N+1, N+1)
        gb = bq[..., c].mean(axis=0)
        g_obs = gb @ gb.T
        gi = generalized_inverse(g[:-1, :-1], g_obs)[0]
        schur = float(g[-1, -1] - g[-1, :-1] @ gi @ g[:-1, -1])
        top = float(np.linalg.eigvalsh(0.5 * (g[:-1, :-1] + g[:-1, :-1].T)).max())
        if top > 0:
            best = max(best, math.sqrt(max(schur, 0.0) / top))
    return best


def search(solve, bnodes, fnodes, y, nodes) -> tuple:
    """ŝ minimising Q(s) over log s in [log S_MIN, log S_MAX] and whether it lies inside."""
    lo, hi = math.log(S_MIN), math.log(S_MAX)
    grid = np.linspace(lo, hi, GRID)
    vals = [profile(solve, bnodes, fnodes, y, nodes, math.exp(t))[0] for t in grid]
    i = int(np.argmin(vals))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, GRID - 1)]
    g = (math.sqrt(5) - 1) / 2
    c, d = b - g * (b - a), a + g * (b - a)
    fc = profile(solve, bnodes, fnodes, y, nodes, math.exp(c))[0]
    fd = profile(solve, bnodes, fnodes, y, nodes, math.exp(d))[0]
    while b - a > LOG_TOL:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = profile(solve, bnodes, fnodes, y, nodes, math.exp(c))[0]
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = profile(solve, bnodes, fnodes, y, nodes, math.exp(d))[0]
    t = 0.5 * (a + b)
    inside = lo + 1e-3 < t < hi - 1e-3
    return math.exp(t), inside


def covariance(bnodes, fnodes, y, nodes, s: float, a: np.ndarray) -> np.ndarray:
    """The joint sandwich covariance (HC1) of (a_R, a_G, a_B, s) at the estimate: (3N+1)²
    (module docstring).  ``a`` (N, 3) the coefficients at ``s``."""
    jq, bq, fq, dbq, dfq = _jacobian_passes(bnodes, fnodes, nodes, s, a)
    q, n, p = bq.shape[:3]
    k = q * (q - 1)
    dim = 3 * n + 1
    h, h_obs = np.zeros((dim, dim)), np.zeros((dim, dim))
    psi = np.zeros((p, dim))
    for c in range(3):
        sl = slice(c * n, (c + 1) * n)
        b, bm = bq[..., c], bq[..., c].mean(axis=0)  # (Q, N, P), (N, P)
        jm = jq[..., c].mean(axis=0)
        dev, jdev = b - bm, jq[..., c] - jm
        ddev = dbq[..., c] - dbq[..., c].mean(axis=0)
        fdev = fq[..., c] - fq[..., c].mean(axis=0)
        dfdev = dfq[..., c] - dfq[..., c].mean(axis=0)
        r = y[:, c] - fq[..., c].mean(axis=0) - bm.T @ a[:, c]
        g_bb = bm @ bm.T
        g_bj = bm @ jm
        h_obs[sl, sl], h_obs[sl, -1] = g_bb, g_bj
        h_obs[-1, sl] = g_bj
        h_obs[-1, -1] += jm @ jm
        h[sl, sl] = g_bb - np.einsum("qkp,qjp->kj", dev, dev) / k
        h[sl, -1] = h[-1, sl] = g_bj - np.einsum("qkp,qp->k", dev, jdev) / k
        h[-1, -1] += jm @ jm - (jdev * jdev).sum() / k
        e = np.einsum("qkp,k->qp", dev, a[:, c])
        de = np.einsum("qkp,k->qp", ddev, a[:, c])
        psi[:, sl] = r[:, None] * bm.T + np.einsum("qkp,qp->pk", dev, e) / k
        psi[:, -1] += jm * r + _noise(e, de) + _noise(fdev, dfdev)
    hi = generalized_inverse(h, h_obs)[0]
    cov = hi @ (psi.T @ psi) @ hi * (p / max(p - dim, 1))  # HC1 over the P pixel clusters
    return 0.5 * (cov + cov.T)


def render_nodes(mi, sc, albedo: Albedo, nodes, views: int, l_max: int, per: int, f_seeds,
                 b_seeds, integrator, name):
    """The basis and F at every node: (D, Q, N, T, 3) and (D, Q, T, 3) float64 (T: every
    pixel of every view, concatenated; F zero without ``f_seeds``).  Every node at the same
    seeds; the albedo is left as given."""
    n = (l_max + 1) ** 2
    b_out, f_out = [], []
    try:
        for s in nodes:
            albedo.set(s)
            if f_seeds:
                f_out.append(np.stack([np.concatenate(
                    [np.array(mi.render(sc, sensor=i, spp=per, seed=fitbasis.view_seed(seed, i)),
                              dtype=np.float64)[..., :3].reshape(-1, 3) for i in range(views)])
                    for seed in f_seeds]))
            b_out.append(np.stack([np.concatenate(
                [fitbasis.render_basis_view(sc, l_max, per, fitbasis.view_seed(seed, i),
                                            sensor=i,
                                            integrator=integrator, name=name).reshape(n, -1, 3)
                 for i in range(views)], axis=1) for seed in b_seeds]))
    finally:
        albedo.set(1.0)
    b = np.stack(b_out)
    f = np.stack(f_out) if f_seeds else np.zeros(b.shape[:2] + b.shape[3:])
    return b, f


def fit_scale(solve, bnodes, fnodes, y, nodes, keys, one_bounce: bool, rcond=SCALE_RCOND):
    """The :class:`Scale` and the s to fit at: ``bnodes``/``fnodes`` at the fitted pixels."""
    rel = relative_singular_value(solve, bnodes, fnodes, y, nodes)
    if rel < rcond or len(nodes) < 2:
        reason = ONE_BOUNCE if one_bounce else (
            f"what it changes in the images a change of the lighting also gives: relative "
            f"singular value {rel:.2g}, below {rcond:g}")
        return Scale(None, None, rel, reason, tuple(keys)), 1.0
    s, inside = search(solve, bnodes, fnodes, y, nodes)
    if not inside:
        return Scale(None, None, rel, f"the best scale lies at an end of the range searched, "
                                      f"{S_MIN:g} to {S_MAX:g}", tuple(keys)), 1.0
    return Scale(s, None, rel, None, tuple(keys)), s

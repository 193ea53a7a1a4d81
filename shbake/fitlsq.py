"""Corrected least squares: the linear fit of :mod:`shbake.fit`, with regressors measured in
independent noisy passes (the basis renders), and its sandwich covariance.

The equations are (2') and (3') of :mod:`shbake.fit`'s module docstring, which cites them
(W. A. Fuller, Measurement Error Models, Wiley 1987, §2.2; H. White, Econometrica 48(4), 1980;
J. G. MacKinnon, H. White, J. Econometrics 29, 1985).  This module holds the arithmetic, so
that :mod:`shbake.fitscale` (the albedo scale) solves the same equations without importing the
fit itself.
"""

from __future__ import annotations

import dataclasses

import numpy as np

#: A direction of the coefficients is solved only where the basis renders' noise leaves at
#: least this share of its observed signal (the generalized eigenvalue μ of eq. (2') of
#: :mod:`shbake.fit`); below, the noise would be amplified more than 1/MU_MIN = 20 times.
MU_MIN = 0.05


@dataclasses.dataclass(frozen=True, eq=False)
class Solution:
    """One channel's solution of eq. (2'): the weights a (N,), their covariance (N, N) by eq.
    (3'), and the number of directions dropped as below :data:`MU_MIN` (:mod:`shbake.fit`'s module docstring)."""

    a: np.ndarray
    cov: np.ndarray
    dropped: int


def solve(aq: np.ndarray, y: np.ndarray, regularize: float = 0.0,
          target: np.ndarray | None = None, gamma: np.ndarray | None = None) -> Solution:
    """Eq. (2') and (3') for one channel (:mod:`shbake.fit`'s module docstring): ``aq``
    (Q, N, P) the basis renders of each pass, ``y`` (P,) the image with F removed,
    ``regularize`` λ', ``target`` a₀ (N,) and ``gamma`` the diagonal of Γ (N,; default the
    identity) for eq. (2')'s Tikhonov term.

    A direction left unsolved (μ < :data:`MU_MIN`) is 0 in the solution, which is biased by
    its whole true component; its variance is not the noise's but the square of what the
    corrected equations would put there (its plain component over max(μ, MU_MIN)), so the
    standard errors of the coefficients it involves are as large as the bias the 0 leaves."""
    q, n, p = aq.shape
    assert q >= 2 and y.shape == (p,), (aq.shape, y.shape)
    a_mat = aq.mean(axis=0).T  # (P, N)
    dev = aq - aq.mean(axis=0)  # (Q, N, P): each pass's deviation from the mean
    g_obs = a_mat.T @ a_mat
    noise = np.einsum("qkp,qjp->kj", dev, dev) / (q * (q - 1))  # S of eq. (2')
    g = g_obs - noise
    rhs = a_mat.T @ y
    if regularize > 0:
        lam = regularize * np.trace(g_obs) / n
        pull = lam * (np.eye(n) if gamma is None else np.diag(gamma))
        g = g + pull
        rhs = rhs + pull @ target
        g_obs = g_obs + pull
    gi, dropped, w, mu = generalized_inverse(g, g_obs)
    a = gi @ rhs
    # the score of each pixel at the solution (3'): its data term and its correction term
    psi = (y - a_mat @ a)[:, None] * a_mat \
        + np.einsum("qkp,qp->pk", dev, np.einsum("qjp,j->qp", dev, a)) / (q * (q - 1))
    cov = gi @ (psi.T @ psi) @ gi * (p / max(p - n, 1))
    if mu.size:  # the directions left out
        size = (w.T @ rhs) / np.maximum(mu, MU_MIN)
        cov = cov + (w * size ** 2) @ w.T
    return Solution(a, 0.5 * (cov + cov.T), dropped)


def generalized_inverse(g: np.ndarray, g_obs: np.ndarray) -> tuple:
    """The inverse of the corrected normal matrix ``g`` over the directions where it keeps at
    least :data:`MU_MIN` of the observed ``g_obs`` (the generalized eigenvalues μ of
    (g, g_obs), :mod:`shbake.fit`'s module docstring); the number of directions left out,
    along which the solution is 0 (in the g_obs-whitened eigenbasis of g); and those of them
    ``g_obs`` sees, as their vectors in coefficient space (N, m), scaled so that
    wᵀ g_obs w = 1, and their μ (m,).  A direction ``g_obs`` itself does not see (a basis
    render that is exactly 0) is counted as left out, with no vector."""
    ev, u = np.linalg.eigh(0.5 * (g_obs + g_obs.T))
    ok = ev > 1e-12 * max(float(ev.max()), 1e-300)
    t = u[:, ok] / np.sqrt(ev[ok])  # g_obs-whitening: tᵀ g_obs t = I
    mu, v = np.linalg.eigh(t.T @ (0.5 * (g + g.T)) @ t)
    w = t @ v
    keep = mu >= MU_MIN
    inverse = (w[:, keep] / mu[keep]) @ w[:, keep].T
    return inverse, int((~keep).sum() + (~ok).sum()), w[:, ~keep], mu[~keep]


def corrected_gram(aq: np.ndarray) -> np.ndarray:
    """The unweighted Gram matrix of the noiseless basis, estimated without the basis noise's
    bias: (Q² ĀᵀĀ - Σ_q A_qᵀ A_q) / (Q(Q - 1)), the mean of A_qᵀ A_q' over pairs of different
    passes (independent, so their noise does not add): ``aq`` (Q, N, P) -> (N, N)."""
    q = aq.shape[0]
    tot = aq.sum(axis=0)
    return (tot @ tot.T - np.einsum("qkp,qjp->kj", aq, aq)) / (q * (q - 1))

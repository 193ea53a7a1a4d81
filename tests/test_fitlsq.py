"""shbake.fitlsq (the fit's corrected least squares) on synthetic problems with a known truth:
the regressors measured in Q = 4 noisy passes, as the basis renders are, numpy only.

Reference: the true coefficients the data were made from.  Tolerances are binomial: 300 trials
of 3 coefficients, so a share's standard deviation is about 0.8% near 95%.
"""

import numpy as np

from shbake.fitlsq import solve

P, N, Q = 400, 3, 4
TRUE = np.array([1.0, 0.5, 0.8])


def _trials(collinear: bool, seed: int = 0, trials: int = 300):
    """(coverage of the 95% intervals, mean number of directions left unsolved, bias of the
    plain least squares in units of its spread) over ``trials`` draws."""
    rng = np.random.default_rng(seed)
    cover, dropped, plain = [], [], []
    for _ in range(trials):
        a = rng.normal(size=(P, N))
        if collinear:  # a direction the images barely see: its signal under the noise
            a[:, 2] = 0.999 * a[:, 0] + 0.001 * rng.normal(size=P)
        aq = a.T[None] + 0.3 * rng.normal(size=(Q, N, P))
        y = a @ TRUE + 0.05 * rng.normal(size=P)
        sol = solve(aq, y)
        z = (sol.a - TRUE) / np.sqrt(np.diag(sol.cov))
        cover.append(float((np.abs(z) <= 1.96).mean()))
        dropped.append(sol.dropped)
        plain.append(np.linalg.lstsq(aq.mean(axis=0).T, y, rcond=None)[0] - TRUE)
    plain = np.array(plain)
    return float(np.mean(cover)), float(np.mean(dropped)), plain.mean(0) / plain.std(0)


def test_the_corrected_fit_covers_the_truth_where_plain_least_squares_is_biased():
    """Independent regressors: nothing is left unsolved and the intervals cover the truth at
    the nominal 95% (within 3%: about 4 binomial σ); plain least squares on the same passes'
    mean is pulled toward 0 by over 1 of its own spread (the attenuation eq. (2') removes)."""
    cover, dropped, plain_bias = _trials(collinear=False)
    assert dropped == 0
    assert 0.92 <= cover <= 0.98, cover
    assert (plain_bias < -1).all(), plain_bias


def test_a_direction_left_unsolved_carries_its_bias_as_variance():
    """Two nearly collinear regressors: their difference is under the noise, so that
    direction is left unsolved (0 there) in most trials; its variance is the size of what the
    0 leaves out, so the intervals still cover (measured 97.8%; with the noise's variance
    alone, 47.3%)."""
    cover, dropped, _ = _trials(collinear=True)
    assert dropped > 0.5, dropped
    assert cover >= 0.9, cover

"""Regression checks that know noise: ``shbake diff`` with a noise (given or recorded in the
EXRs), compare's ``mask.exr``, the noise measured from independent passes, and the
``image_regression`` fixture's reference paths and regeneration.

Oracles: closed forms for Gaussian noise of known sigma (synthetic, where the sigma must be
known exactly, which no render gives), compare's own metrics.json, and independent Mitsuba
renders with other seeds for the pass/fail behaviour on real Monte-Carlo noise."""

import math
import os
import re

import numpy as np
import pytest

import shbake
from shbake.compare import compare, write_report
from shbake.imagediff import (NOISE_KEY, SIGMAS, diff_files, noise_attributes, noise_check,
                              noise_from_passes)
from shbake.testing import measure_noise, read_reference
from tests.helpers import run_cli, sun_map, write_exr

pytest_plugins = ["pytester"]

LUMA = np.array([0.2126, 0.7152, 0.0722])


def _image(h=64, w=64):
    """A fixed positive image with structure (a gradient and a bright blob)."""
    y, x = np.mgrid[0:h, 0:w] / max(h, w)
    lum = 0.4 + 0.5 * x + 2.0 * np.exp(-((x - 0.6) ** 2 + (y - 0.4) ** 2) / 0.02)
    return np.ascontiguousarray((lum[..., None] * [1.0, 0.9, 0.8]).astype(np.float32))


def _gray_noise(rng, shape, sigma):
    """Gaussian noise of std ``sigma`` (scalar or (H, W)) equal in R, G and B: its luminance
    has the same std, as the Rec.709 weights sum to 1."""
    n = rng.standard_normal(shape[:2]) * sigma
    return np.repeat(n[..., None], 3, -1)


# ----------------------------------------------------------------------------------------------
# Noise from independent passes
# ----------------------------------------------------------------------------------------------
def test_noise_from_passes_closed_form(rng):
    """P passes of a fixed image plus Gaussian noise of std sigma: the noise of their mean is
    sigma / sqrt(P) / mean luminance.  The estimate's relative sampling error is
    1 / sqrt(2 N (P - 1)) (the chi-square spread of N·(P - 1) degrees of freedom, halved by the
    square root); one estimate is within 4 of them, and over 300 small trials their spread is
    that figure within 15 % (the spread of a standard deviation from 300 draws is ~4 %)."""
    img = _image()
    mean_y = float((img @ LUMA).mean())
    sigma, P = 0.05, 4
    passes = np.stack([img + _gray_noise(rng, img.shape, sigma) for _ in range(P)])
    est = noise_from_passes(passes)
    true = sigma / math.sqrt(P) / mean_y
    rel_err = 1 / math.sqrt(2 * img.shape[0] * img.shape[1] * (P - 1))  # 0.0064
    assert est == pytest.approx(true, rel=4 * rel_err)

    small, P = img[:16, :16], 3
    true = sigma / math.sqrt(P) / float((small @ LUMA).mean())
    ratios = [noise_from_passes(np.stack([small + _gray_noise(rng, small.shape, sigma)
                                          for _ in range(P)])) / true for _ in range(300)]
    assert np.mean(ratios) == pytest.approx(1, abs=4 * rel_err / math.sqrt(300) + 0.01)
    assert np.std(ratios) == pytest.approx(1 / math.sqrt(2 * 256 * (P - 1)), rel=0.15)


def test_measure_noise_renders_independent_seeds(rng):
    """measure_noise calls render(seed), render(seed + 1), ... and returns their mean and the
    noise of that mean (the same figure as noise_from_passes on the same passes)."""
    img = _image(32, 32)
    seen = []

    def render(seed):
        seen.append(seed)
        return img + _gray_noise(np.random.default_rng(seed), img.shape, 0.1)

    mean, noise = measure_noise(render, passes=5, seed=40)
    assert seen == [40, 41, 42, 43, 44]
    passes = np.stack([render(s) for s in range(40, 45)]).astype(np.float32)
    assert np.array_equal(mean, passes.mean(axis=0))
    assert noise == noise_from_passes(passes)
    assert noise == pytest.approx(0.1 / math.sqrt(5) / float((img @ LUMA).mean()), rel=0.1)
    with pytest.raises(shbake.UsageError, match="passes must be an integer >= 2"):
        measure_noise(render, passes=1)


# ----------------------------------------------------------------------------------------------
# The rule, on synthetic images of known noise
# ----------------------------------------------------------------------------------------------
def test_noise_check_passes_noise_and_fails_a_5_percent_change(rng):
    """Two independent noisy copies of one image (noise growing with brightness, like a
    render's), with their true noise figures: 200 pairs all pass at tol 0.01 although their
    rel-rmse is ~14 times the tolerance (a 4-sigma rule fails noise alone ~1 in 10^4), and the
    same pairs with the image 5 % brighter all fail (by the mean shift: 0.05 against a limit of
    0.01 + 4 · 0.14 / 64 = 0.019)."""
    img = _image()
    lum = img @ LUMA
    sigma = 0.1 * np.sqrt(lum)  # per pixel
    n = float(np.sqrt(np.mean(sigma ** 2)) / lum.mean())  # each image's noise, ~0.1
    values, passed, scaled = [], [], []
    for _ in range(200):
        a = img + _gray_noise(rng, img.shape, sigma)
        b = img + _gray_noise(rng, img.shape, sigma)
        c = noise_check(a, b, n, n, tol=0.01)
        values.append(math.hypot(c.excess, c.noise))
        passed.append(c.passed)
        scaled.append(noise_check(1.05 * a, b, n, n, tol=0.01))
    assert all(passed) and min(values) > 10 * 0.01
    assert not any(c.passed for c in scaled)
    assert all(abs(c.shift) > c.shift_limit for c in scaled)
    assert scaled[0].shift_limit == pytest.approx(0.01 + SIGMAS * math.sqrt(2) * n / 64)


def test_noise_check_catches_a_change_in_a_few_pixels(rng, monkeypatch):
    """A 2x2 block of the bright blob twice as bright (4 pixels of 4096) fails: its squared
    differences spread so widely that, measured from the pixels alone, the allowance would
    let it through; bounded by NOISE_SPREAD it cannot (checked both ways, 20 noise draws)."""
    import shbake.imagediff as imagediff

    img = _image()
    lum = img @ LUMA
    sigma = 0.1 * np.sqrt(lum)
    n = float(np.sqrt(np.mean(sigma ** 2)) / lum.mean())
    for _ in range(20):
        a, b = (img + _gray_noise(rng, img.shape, sigma) for _ in range(2))
        a[24:26, 38:40] *= 2
        assert not noise_check(a, b, n, n, tol=0.01).passed
        with monkeypatch.context() as m:
            m.setattr(imagediff, "NOISE_SPREAD", math.inf)  # the allowance measured alone
            assert noise_check(a, b, n, n, tol=0.01).passed


def test_noise_check_zero_noise_is_the_plain_rule(rng):
    img = _image(16, 16)
    lum = img.astype(np.float64) @ LUMA
    c = noise_check(img * 1.005, img, 0.0, 0.0, tol=0.01)
    rms = 0.005 * math.sqrt(np.mean(lum ** 2)) / lum.mean()  # 0.0056: a scale's rel-rmse
    assert c.passed and c.excess == pytest.approx(rms, rel=1e-5) and c.excess_limit == 0.01
    assert not noise_check(img * 1.02, img, 0.0, 0.0, tol=0.01).passed
    assert noise_check(img, img, 0.3, 0.3, tol=0.0).passed  # identical images always pass


# ----------------------------------------------------------------------------------------------
# Mitsuba: two seeds of one render, compare's report and mask
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def two_reports(tmp_path_factory):
    """Two compare reports of one scene (the default sphere under a soft sun, 32², 256 spp in 4
    passes) with different seeds: each image's noise is ~6 %, so they differ by ~8 %."""
    folder = tmp_path_factory.mktemp("reports")
    env = sun_map(32)
    out = []
    for seed in (0, 1000):
        rep = compare(env, l_max=2, spp=256, size=32, passes=4, seed=seed)
        write_report(rep, folder / f"seed{seed}")
        out.append((folder / f"seed{seed}", rep))
    return out


def _value(stdout: str) -> float:
    return float(re.match(r"rel-rmse (\S+?),? ", stdout).group(1))


def test_two_seeds_pass_diff_and_5_percent_fails(two_reports, tmp_path):
    (r1, rep1), (r2, rep2) = two_reports
    ref, img, mask = r1 / "groundtruth.exr", r2 / "groundtruth.exr", r1 / "mask.exr"
    n1, n2 = rep1.metrics["noise_rel_rmse"], rep2.metrics["noise_rel_rmse"]
    assert 0.03 < n1 < 0.1 and 0.03 < n2 < 0.1  # the test means something at tol 0.01
    assert read_reference(ref)[1] == n1  # recorded exactly

    # the noise each records: the difference is noise (~8 %), which passes
    r = run_cli("diff", img, ref, "--mask", mask)
    assert r.returncode == 0, r.stdout + r.stderr
    assert _value(r.stdout) > 5 * 0.01 and "noise" in r.stdout and ": pass" in r.stdout

    # the same pixels with no noise recorded: the plain rule fails, --noise passes
    bare_ref, bare_img = tmp_path / "ref.exr", tmp_path / "img.exr"
    shbake.write_exr(bare_ref, shbake.read_exr(ref).pixels)
    shbake.write_exr(bare_img, shbake.read_exr(img).pixels)
    assert run_cli("diff", bare_img, bare_ref, "--mask", mask).returncode == 1
    r = run_cli("diff", bare_img, bare_ref, "--mask", mask, "--noise", f"{n2:.4g}")
    assert r.returncode == 0, r.stdout
    # the reference without a record is taken to be as noisy as the image
    d = diff_files(bare_img, bare_ref, mask=mask, noise=n2)
    assert d.noise.reference_noise == d.noise.image_noise == n2

    # 5 % brighter fails, by its mean shift, with the noise recorded and with --noise
    brighter = tmp_path / "brighter.exr"
    shbake.write_exr(brighter, 1.05 * shbake.read_exr(img).pixels, attributes=noise_attributes(n2))
    r = run_cli("diff", brighter, ref, "--mask", mask)
    assert r.returncode == 1 and "FAIL" in r.stdout and "beyond" in r.stdout, r.stdout
    assert run_cli("diff", brighter, bare_ref, "--mask", mask, "--noise", n2).returncode == 1
    d = diff_files(brighter, ref, mask=mask)
    assert d.noise.shift == pytest.approx(0.05, abs=4 * d.noise.noise / math.sqrt(rep1.mask.sum()))


def test_diff_with_the_mask_reproduces_compare(two_reports):
    """diff sh.exr groundtruth.exr --mask mask.exr gives compare's rel_rmse to 1e-6 (through
    the printed line; 1e-9 through the library), and with the noise the EXRs record (sh.exr:
    0) its excess_rel_rmse; without the mask the silhouette counts and the figure differs."""
    folder, rep = two_reports[0]
    m = rep.metrics
    sh, gt, mask = folder / "sh.exr", folder / "groundtruth.exr", folder / "mask.exr"
    assert np.array_equal(shbake.read_exr(mask).pixels[..., 0] > 0.5, rep.mask)
    r = run_cli("diff", sh, gt, "--mask", mask, "--tol", "1")
    assert r.returncode == 0, r.stderr
    assert _value(r.stdout) == pytest.approx(m["rel_rmse"], abs=1e-6)
    d = diff_files(sh, gt, mask=mask, tol=1)
    assert d.value == pytest.approx(m["rel_rmse"], abs=1e-9)
    assert d.noise.image_noise == 0 and d.noise.reference_noise == m["noise_rel_rmse"]
    assert d.noise.excess == pytest.approx(m["excess_rel_rmse"], abs=1e-9)
    unmasked = diff_files(sh, gt, tol=1).value
    assert unmasked > 1.5 * m["rel_rmse"]


def test_noise_only_for_rel_rmse(two_reports):
    folder, _ = two_reports[0]
    gt, mask = folder / "groundtruth.exr", folder / "mask.exr"
    for metric in ("psnr", "max-rel"):
        r = run_cli("diff", gt, gt, "--metric", metric, "--noise", "0.05")
        assert r.returncode == 2
        assert f"--noise applies to --metric rel-rmse only, not --metric {metric}" in r.stderr
    r = run_cli("diff", gt, gt, "--metric", "psnr", "--mask", mask)  # a record is not used
    assert r.returncode == 0 and "noise" not in r.stdout
    for bad in ("-0.1", "nan", "x"):
        r = run_cli("diff", gt, gt, "--noise", bad)
        assert r.returncode == 2 and "--noise must be" in r.stderr, r.stderr


def test_a_broken_noise_record_is_named(tmp_path):
    img = _image(8, 8)
    bad = write_exr(tmp_path / "bad.exr", {"RGB": img}, {NOISE_KEY: "lots"})
    r = run_cli("diff", bad, bad)
    assert r.returncode == 2 and f"{bad}: the {NOISE_KEY} attribute is 'lots'" in r.stderr


# ----------------------------------------------------------------------------------------------
# The image_regression fixture: paths relative to the test file, regeneration
# ----------------------------------------------------------------------------------------------
INNER_TEST = """
import os
import numpy as np

def test_render(image_regression):
    img = np.full((8, 8, 3), 0.5, np.float32) * float(os.environ.get("SCALE", "1"))
    image_regression(img, os.path.join("refs", "deep", "flat.exr"), noise=0.01)
"""


def test_regenerate_creates_the_folder_beside_the_test_file(pytester, monkeypatch):
    """--shbake-regenerate writes a missing reference folder (refs/deep, two levels), beside
    the test file (sub/), not in the working folder; a later run from another working folder
    finds it and passes; a 5 % brighter image fails."""
    monkeypatch.delenv("SHBAKE_REGENERATE", raising=False)
    pytester.makeconftest('pytest_plugins = ["shbake.testing"]')
    sub = pytester.mkpydir("sub")
    (sub / "test_inner.py").write_text(INNER_TEST)
    elsewhere = pytester.mkdir("elsewhere")

    r = pytester.runpytest("-p", "no:cacheprovider", "sub/test_inner.py")
    r.assert_outcomes(failed=1)  # no reference yet
    assert "no stored reference" in r.stdout.str()
    r = pytester.runpytest("-p", "no:cacheprovider", "--shbake-regenerate", "sub/test_inner.py")
    r.assert_outcomes(passed=1)
    ref = sub / "refs" / "deep" / "flat.exr"
    assert ref.is_file() and not (pytester.path / "refs").exists()
    img, noise = read_reference(ref)
    assert noise == 0.01 and np.all(img == 0.5)

    monkeypatch.chdir(elsewhere)
    test_file = str(sub / "test_inner.py")
    pytester.runpytest("-p", "no:cacheprovider", test_file).assert_outcomes(passed=1)
    monkeypatch.setenv("SCALE", "1.05")
    pytester.runpytest("-p", "no:cacheprovider", test_file).assert_outcomes(failed=1)

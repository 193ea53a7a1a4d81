"""Image regression metrics (shbake.imagediff, ``shbake diff``) that cannot lie: identical images
pass under every metric, and a reference without a positive mean is refused rather than turned
into a pass.  (``shbake diff`` on renders, with a mask: tests/test_compare.py.)"""

import numpy as np

from tests.helpers import run_cli, write_exr


def test_diff_cannot_lie(tmp_path):
    """Identical images always pass; a reference with a negative mean no longer turns a
    completely different image into a pass; an all-zero reference against itself passes."""
    zero = write_exr(tmp_path / "zero.exr", {"RGB": np.zeros((4, 8, 3), np.float32)})
    for metric in ("rel-rmse", "psnr", "max-rel"):
        r = run_cli("diff", zero, zero, "--metric", metric)
        assert r.returncode == 0 and "pass" in r.stdout, (metric, r.stderr)
    neg = write_exr(tmp_path / "neg.exr", {"RGB": np.full((4, 8, 3), -1.0, np.float32)})
    other = write_exr(tmp_path / "other.exr", {"RGB": np.full((4, 8, 3), 5.0, np.float32)})
    r = run_cli("diff", other, neg)
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "neg.exr: the reference's mean luminance is -1, not positive" in r.stderr
    r = run_cli("diff", other, neg, "--metric", "max-rel")
    assert r.returncode == 1 and "FAIL" in r.stdout  # 6x off: fails, as it should

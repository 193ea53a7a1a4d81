"""Diagnostics (shbake.diagnostics), what every bake records about its E(n), against brute
force: the minimum of E (vs a million random normals), the negative fraction (vs random
sampling), the truncation and window costs (vs brute-force cosine integration of the map); and
how they are written (JSON, strict even where a figure is undefined) and shown (``shbake info``)."""

import json
import math

import numpy as np
import pytest

import shbake
from shbake import diagnostics
from tests.helpers import brute_force_irradiance, run_cli, sun_over_dark_ground, write_exr


@pytest.fixture(scope="module")
def sunny():
    return sun_over_dark_ground(32)


def test_minimum_against_a_million_random_normals(sunny, rng):
    sh = shbake.bake(sunny, l_max=2)
    n = rng.normal(size=(1_000_000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    e = sh.irradiance_at(n)
    found = np.array(sh.diagnostics.min_irradiance)
    assert (found <= e.min(axis=0) + 1e-12).all()  # never above what sampling finds
    assert np.allclose(found, e.min(axis=0), atol=1e-4 * e.max())  # and essentially it
    for c in range(3):  # E at the reported direction is the reported value
        d = np.array(sh.diagnostics.min_direction[c])
        assert math.isclose(sh.irradiance_at(d[None])[0, c], found[c], rel_tol=1e-9, abs_tol=1e-12)
    frac = np.mean(e < 0, axis=0)  # σ = sqrt(p(1-p)/1e6) < 5e-4
    assert np.allclose(sh.diagnostics.negative_fraction, frac, atol=3e-3)


def test_truncation_and_window_cost_against_brute_force(sunny):
    """The reported RMS (over the sphere, relative to mean E, luminance) of E_{<=l_max} and of
    the windowed E against the map's exact irradiance from brute-force cosine integration at
    400 evenly spread normals (their sphere average is good to a few %)."""
    n = diagnostics.fibonacci_sphere(400)
    exact = brute_force_irradiance(sunny, n, n_theta=256) @ np.array([0.2126, 0.7152, 0.0722])
    for window in ("none", "hann", "auto"):
        sh = shbake.bake(sunny, l_max=2, window=window)
        e = sh.irradiance_at(n) @ np.array([0.2126, 0.7152, 0.0722])
        rms = math.sqrt(np.mean((e - exact) ** 2)) / exact.mean()
        d = sh.diagnostics
        reported = d.truncation_rel_rmse if window == "none" else d.window.cost_rel_rmse
        assert reported == pytest.approx(rms, rel=0.05), window


def test_diagnostics_in_json_and_info(tmp_path, sunny):
    env = write_exr(tmp_path / "sun.exr", {"RGB": sunny})
    out = tmp_path / "e.json"
    assert run_cli("bake", env, "-o", out, "--window", "auto", "-q").returncode == 0
    d = json.loads(out.read_text())["diagnostics"]
    for key in ("min_irradiance", "min_direction", "negative_fraction", "truncation_rel_rmse"):
        assert key in d
    assert d["window"]["type"] == "auto" and min(d["window"]["unwindowed_min_irradiance"]) < 0
    r = run_cli("info", out)
    assert r.returncode == 0 and "min E" in r.stdout and "window: auto" in r.stdout
    assert "truncation error of E" in r.stdout
    r = run_cli("bake", env, "--window", "sloan:-2")
    assert r.returncode == 2 and "lambda" in r.stderr


@pytest.mark.parametrize("value", [0.0, -1.0])
def test_maps_without_positive_mean_write_strict_json(tmp_path, value):
    """An all-zero or all-negative map has no mean irradiance to be relative to: the truncation
    figure is null with its reason, and the file is strict JSON (no NaN), through the CLI too."""
    import warnings

    img = np.full((8, 16, 3), value, np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sh = shbake.bake(img, window="hann")
    text = shbake.jsonio.dumps(sh)

    def refuse(name):
        raise AssertionError(f"non-strict JSON constant {name}")

    data = json.loads(text, parse_constant=refuse)
    d = data["diagnostics"]
    assert d["truncation_rel_rmse"] is None and "not positive" in d["truncation_rel_rmse_reason"]
    assert d["window"]["cost_rel_rmse"] is None and "not positive" in d["window"]["cost_rel_rmse_reason"]
    src = write_exr(tmp_path / "z.exr", {"RGB": img})
    r = run_cli("bake", src, "-o", tmp_path / "z.json", "-q")
    assert r.returncode == 0, r.stderr
    json.loads((tmp_path / "z.json").read_text(), parse_constant=refuse)
    r = run_cli("info", tmp_path / "z.json")
    assert r.returncode == 0 and "undefined: the map's mean irradiance" in r.stdout

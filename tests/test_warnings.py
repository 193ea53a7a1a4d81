"""Warnings that matter: E < 0 on the sphere, and negative pixels by their share of the energy.

The references are computed here, independently of the diagnostics: E of the baked SH on a
dense lat-long grid (``SH.irradiance_map``) for the share of the sphere and the minimum, and
the negative values' share of the energy from the map with sin θ row weights.
"""

from __future__ import annotations

import math
import re
import warnings

import numpy as np
import pytest

import shbake
from shbake.baking import QUIET_NEGATIVE_ENERGY
from shbake.conventions import latlong_directions

from helpers import run_cli, sun_map, write_exr


def _caught(**kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sh = shbake.bake(**kw)
    return sh, caught


def _of(caught, category):
    return [str(w.message) for w in caught if issubclass(w.category, category)]


def _grid_figures(sh, width=512):
    """(the largest channel's share of the sphere with E < 0, min E over the channels) on a
    dense lat-long grid, each row weighted by its solid angle (sin θ)."""
    e = sh.irradiance_map(width).astype(np.float64)
    theta = np.arccos(np.clip(latlong_directions(width, width // 2)[:, 0, 1], -1, 1))
    w = np.sin(theta)[:, None] * np.ones(width)[None]
    share = max(float(np.sum(w * (e[..., c] < 0)) / w.sum()) for c in range(3))
    return share, float(e.min())


def test_sunny_map_warns_e_below_zero_and_lights_1_does_not():
    img = sun_map(64)
    sh, caught = _caught(source=img)
    (msg,) = _of(caught, shbake.NegativeIrradianceWarning)
    share, low = _grid_figures(sh)
    m = re.search(r"E < 0 on ([\d.]+)% of the sphere \(min E (-[\d.e-]+) \(R\)", msg)
    assert m, msg
    # the share within 0.3 percentage points (16384 points vs the grid), the minimum at or
    # below the grid's (it is refined between grid points) and within 2 % of it
    assert float(m.group(1)) == pytest.approx(100 * share, abs=0.3)
    assert float(m.group(2)) <= low + 1e-6 and float(m.group(2)) == pytest.approx(low, rel=0.02)
    assert "lights=1" in msg and "window=auto" in msg
    # with the sun as a directional light the rest is smooth and E stays positive
    sh, caught = _caught(source=img, lights=1)
    assert len(sh.lights) == 1 and not _of(caught, shbake.NegativeIrradianceWarning)
    assert _grid_figures(sh)[1] > 0
    # a window already asked for is not named again
    _, caught = _caught(source=img, window="hann")
    for msg in _of(caught, shbake.NegativeIrradianceWarning):
        assert "window=" not in msg and "lights=1" in msg


def _energy_share(img):
    """|Σ ω min(L, 0)| / Σ ω |L| with Rec.709 weights, ω ∝ sin θ of the row centre."""
    h = img.shape[0]
    theta = math.pi * np.arange(h) / (h - 1)  # shbake's rows: centres from pole to pole
    w = np.maximum(np.sin(theta), math.pi / (8 * (h - 1)))[:, None, None]  # the polar caps
    v = img.astype(np.float64) * np.array([0.2126, 0.7152, 0.0722]) * w
    return float(-np.minimum(v, 0).sum() / np.abs(v).sum())


def test_negative_pixels_quiet_below_the_share_and_warn_above(tmp_path):
    rng = np.random.default_rng(7)
    img = np.ones((32, 64, 3), np.float32)
    noise = img.copy()
    noise[rng.random(img.shape) < 0.01] = -1e-3  # ~1 % of the values, each tiny
    want = _energy_share(noise)
    assert want < QUIET_NEGATIVE_ENERGY / 5
    sh, caught = _caught(source=noise)
    assert not _of(caught, shbake.NegativePixelsWarning)
    assert sh.source.negative_pixels == int(np.count_nonzero(noise < 0))
    assert sh.source.negative_energy == pytest.approx(want, rel=0.05)  # row weights: ~1 %
    # shbake info still shows them
    p = write_exr(tmp_path / "noise.exr", {"RGB": noise})
    out = tmp_path / "noise.json"
    assert run_cli("bake", p, "-o", out).returncode == 0
    r = run_cli("info", out)
    assert f"negative pixel values: {sh.source.negative_pixels} kept" in r.stdout, r.stdout

    big = img.copy()
    big[10:14, 20:30] = -0.5
    want = _energy_share(big)
    sh, caught = _caught(source=big)
    (msg,) = _of(caught, shbake.NegativePixelsWarning)
    m = re.search(r"(\d+) negative pixel values kept, ([\d.]+)% of the map's energy", msg)
    assert m and int(m.group(1)) == 120, msg
    assert float(m.group(2)) == pytest.approx(100 * want, rel=0.05)
    assert "clamp_negative=True" in msg


def test_cli_warns_in_flags_and_the_batch_marks_the_row(tmp_path):
    sunny = write_exr(tmp_path / "sunny.exr", {"RGB": sun_map(32)})
    flat = write_exr(tmp_path / "flat.exr", {"RGB": np.ones((32, 64, 3), np.float32)})
    r = run_cli("bake", sunny, "-o", tmp_path / "s.json")
    assert r.returncode == 0
    lines = [x for x in r.stderr.splitlines() if "E < 0" in x]
    assert len(lines) == 1 and lines[0].startswith("shbake bake: warning: ")
    assert "--sun takes the sun out" in lines[0] and "--window auto" in lines[0]
    r = run_cli("bake", sunny, "--sun", "-o", tmp_path / "s.json")
    assert r.returncode == 0 and "E < 0" not in r.stderr
    r = run_cli("bake", sunny, flat, "-o", f"{tmp_path / 'out'}/")
    assert r.returncode == 0
    rows = {line.split()[0]: line for line in r.stdout.splitlines() if ".exr" in line}
    marked = [name for name, line in rows.items() if "*" in line]
    assert [n.endswith("sunny.exr") for n in marked] == [True], r.stdout
    assert "* E < 0 on part of the sphere" in r.stdout
    # a skipped map's row is marked by the same rule, from the JSON it kept
    for _ in range(2):
        r = run_cli("bake", sunny, flat, "-o", f"{tmp_path / 'again'}/", "--skip-unchanged")
    rows = {line.split()[0]: line for line in r.stdout.splitlines() if ".exr" in line}
    assert all("skipped" in line for line in rows.values()), r.stdout
    assert [n.endswith("sunny.exr") for n, line in rows.items() if "*" in line] == [True]

"""Probes and scenes: the back-face warning of probes and grids, a compare scene without
``$envmap``, and the shipped scenes loading without a Mitsuba warning.

The Cornell box (``scenes/cbox.xml``) is the 2×2×2 room |x|, |y|, |z| <= 1: its centre sees no
back face, a point on its ceiling plane (y = 1) sees 48 % of its rays hit back faces
(:data:`shbake.probes.capture.ON_GEOMETRY_FRACTION` is 5 %).  Captures are tiny (8 rows,
16 spp): the warning comes from the back-face rays, not from the capture.
"""

from __future__ import annotations

import glob
import os
import warnings

import numpy as np
import pytest

import shbake
from shbake.probes import ProbeGeometryWarning, bake_grid, bake_probe, save_grid
from shbake.probes.capture import ON_GEOMETRY_FRACTION

from helpers import ROOT, run_cli, sun_map, write_exr

CBOX = os.path.join(ROOT, "scenes", "cbox.xml")
TINY = dict(spp=16, height=8, batches=2)


def _geometry_warnings(fn, *args, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = fn(*args, **kw)
    return out, [str(w.message) for w in caught if issubclass(w.category, ProbeGeometryWarning)]


def test_probe_on_the_ceiling_warns_and_the_centre_does_not():
    probe, msgs = _geometry_warnings(bake_probe, CBOX, (0, 1, 0), **TINY)
    assert probe.backface_fraction > ON_GEOMETRY_FRACTION and not probe.inside
    (msg,) = msgs
    assert "on or next to geometry" in msg and f"{100 * probe.backface_fraction:.0f}%" in msg
    centre, msgs = _geometry_warnings(bake_probe, CBOX, (0, 0, 0), **TINY)
    assert centre.backface_fraction == 0.0 and not msgs
    # the README's probe point is inside the room: lit, far above the ceiling's L00
    assert centre.sh.radiance[0, 1] > 100 * abs(probe.sh.radiance[0, 1])
    r = repr(centre)
    assert r.startswith("Probe(position=(0.0, 0.0, 0.0), l_max=2, frame=") and "array" not in r


def test_grid_counts_the_flagged_probes(tmp_path):
    grid, msgs = _geometry_warnings(bake_grid, CBOX, bbox=(0, 0, 0, 0, 1, 0), res=(1, 2, 1),
                                    quiet=True, **TINY)
    assert grid.on_geometry.tolist() == [[[False], [True]]]
    (msg,) = msgs
    assert msg.startswith("1 of 2 probes see back faces in more than 5% of directions")
    save_grid(grid, tmp_path / "g.npz")
    r = run_cli("info", tmp_path / "g.npz")
    assert "(inside or on geometry): 1" in r.stdout, r.stdout
    r = repr(grid)
    assert r.startswith("ProbeGrid(res=(1, 2, 1), bbox=") and "array" not in r and len(r) < 200


def test_compare_on_a_scene_without_envmap_names_the_parameter(tmp_path):
    p = write_exr(tmp_path / "sun.exr", {"RGB": sun_map(16)})
    r = run_cli("compare", p, "--scene", CBOX, "--spp", 8, "--size", 8, "-o", tmp_path / "c")
    assert r.returncode != 0
    lines = [x for x in r.stderr.splitlines() if "error" in x]
    assert len(lines) == 1 and "has no $envmap parameter" in lines[0], r.stderr
    assert "could not load" not in r.stderr


def _mitsuba_log(fn):
    """The (level, text) lines Mitsuba logs while ``fn()`` runs (its own logger's appender)."""
    mi = shbake.backend.mitsuba()

    class Catch(mi.Appender):
        def __init__(self):
            super().__init__()
            self.lines = []

        def append(self, level, text):
            self.lines.append((level, text))

        def log_progress(self, *args):
            pass

    logger = mi.logger()
    catch = Catch()
    logger.add_appender(catch)
    try:
        fn()
    finally:
        logger.remove_appender(catch)
    return catch.lines


@pytest.mark.parametrize("path", sorted(glob.glob(os.path.join(ROOT, "scenes", "*.xml"))),
                         ids=os.path.basename)
def test_shipped_scenes_load_without_mitsuba_warnings(path, tmp_path):
    mi = shbake.backend.mitsuba()
    text = open(path).read()
    params = {k: v for k, v in (("spp", "4"), ("size", "8")) if f"${k}" in text}
    if "$envmap" in text:
        params["envmap"] = write_exr(tmp_path / "env.exr", {"RGB": sun_map(8)})
    lines = _mitsuba_log(lambda: mi.load_file(path, **params))
    warned = [text for level, text in lines if level >= mi.LogLevel.Warn]
    assert not warned, warned


def test_the_log_capture_sees_a_warning(tmp_path):
    """The check above can fail: a non-uniformly scaled sphere (what ellipsoid.xml was) warns."""
    mi = shbake.backend.mitsuba()
    lines = _mitsuba_log(lambda: mi.load_dict({"type": "sphere", "to_world":
                                               mi.ScalarTransform4f().scale([1.3, 0.65, 0.9])}))
    assert any(level >= mi.LogLevel.Warn and "non-uniform" in text for level, text in lines)

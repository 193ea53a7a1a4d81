"""Shared fixtures: fixed seeds, small EXR files written on the fly, Mitsuba."""

import os
import subprocess
import sys

import numpy as np
import pytest

pytest_plugins = ["shbake.testing"]  # the image_regression fixture

from hypothesis import settings as _hyp  # noqa: E402

# Property-based tests: a fixed seed (derandomize), no example database (a clean clone and a
# developer's machine run the same examples), no per-example deadline (Mitsuba's first JIT).
_hyp.register_profile("shbake", derandomize=True, database=None, deadline=None,
                      print_blob=True)
_hyp.load_profile("shbake")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


@pytest.fixture(scope="session")
def mi():
    from shbake.backend import mitsuba

    return mitsuba()


def write_exr(path, channels: dict, header: dict | None = None):
    """Write an EXR with the OpenEXR binding (contiguous arrays; ZIP unless told otherwise)."""
    import OpenEXR

    h = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    h.update(header or {})
    chans = {k: np.ascontiguousarray(v) for k, v in channels.items()}
    with OpenEXR.File(h, chans) as f:
        f.write(str(path))
    return str(path)


def sun_map(height: int, sun=(0.45, 0.62, -0.64), sigma: float = 0.25, power: float = 40.0):
    """A synthetic sky: a soft gradient (brighter up) plus a Gaussian "sun" lobe of angular
    width ``sigma`` (radians) towards ``sun``; (H, 2H, 3) float32 in shbake's lat-long mapping."""
    from shbake.conventions import latlong_directions

    d = latlong_directions(2 * height, height)
    s = np.asarray(sun, float) / np.linalg.norm(sun)
    sky = (0.3 + 0.25 * d[..., 1:2]) * np.array([0.6, 0.8, 1.0])
    lobe = power * np.exp((d @ s - 1.0) / sigma ** 2)[..., None] * np.array([1.0, 0.9, 0.75])
    return np.ascontiguousarray(sky + lobe, dtype=np.float32)


def run_cli(*args, env=None, cwd=None, timeout=120):
    """Run the command line (cli.py) in a fresh process; returns CompletedProcess."""
    e = dict(os.environ)
    e.update(env or {})
    return subprocess.run([sys.executable, os.path.join(ROOT, "cli.py"), *map(str, args)],
                          capture_output=True, text=True, env=e, cwd=cwd, timeout=timeout)


def emitter_eval(mi, image, dirs):
    """Radiance of Mitsuba's own envmap emitter (to_world = identity) at unit directions (n, 3)."""
    import drjit as dr

    em = mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(np.ascontiguousarray(image, np.float32))})
    d = np.asarray(dirs, np.float32)
    si = dr.zeros(mi.SurfaceInteraction3f, d.shape[0])
    si.wi = mi.Vector3f(-d[:, 0], -d[:, 1], -d[:, 2])  # eval() looks along -wi
    return np.asarray(em.eval(si)).T.astype(np.float64)

"""Shared test helpers and oracles: input files and synthetic maps made on the fly, the command
line run in this process or in a fresh one, and the independent references several test files
check against (Mitsuba's own emitter for a map's radiance, an exact sphere quadrature, brute-force
cosine integration for a map's irradiance).

Test modules import from here (never from one another).  The command line runs in-process
(:func:`run_cli`: ``shbake.cli.main``, with its settings, signal handlers, working folder and
environment restored afterwards), which is what most tests need; :func:`run_process` starts a
fresh interpreter for what only a process shows: signals, the console script's exit, fork,
a backend that cannot load, the environment read at start-up.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import os
import re
import signal
import subprocess
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: A generous bound for a child process, so that a hung one fails the test instead of the run;
#: far above what any passing run takes on a loaded 2-core machine.
PROCESS_TIMEOUT = 1800


def write_exr(path, channels: dict, header: dict | None = None):
    """Write an EXR with the OpenEXR binding (contiguous arrays; ZIP unless told otherwise)."""
    import OpenEXR

    h = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    h.update(header or {})
    chans = {k: np.ascontiguousarray(v) for k, v in channels.items()}
    with OpenEXR.File(h, chans) as f:
        f.write(str(path))
    return str(path)


def huge_header_file(tmp_path, img, w, h):
    """A valid small EXR whose dataWindow attribute is patched to declare w×h pixels."""
    import struct

    import OpenEXR

    p = write_exr(tmp_path / "huge.exr", {"RGB": img}, {"compression": OpenEXR.NO_COMPRESSION})
    data = bytearray(open(p, "rb").read())
    key = b"dataWindow\0box2i\0" + struct.pack("<i", 16)
    at = data.index(key) + len(key)
    data[at:at + 16] = struct.pack("<4i", 0, 0, w - 1, h - 1)
    open(p, "wb").write(bytes(data))
    return p


def sun_map(height: int, sun=(0.45, 0.62, -0.64), sigma: float = 0.25, power: float = 40.0):
    """A synthetic sky: a soft gradient (brighter up) plus a Gaussian "sun" lobe of angular
    width ``sigma`` (radians) towards ``sun``; (H, 2H, 3) float32 in shbake's lat-long mapping."""
    from shbake.conventions import latlong_directions

    d = latlong_directions(2 * height, height)
    s = np.asarray(sun, float) / np.linalg.norm(sun)
    sky = (0.3 + 0.25 * d[..., 1:2]) * np.array([0.6, 0.8, 1.0])
    lobe = power * np.exp((d @ s - 1.0) / sigma ** 2)[..., None] * np.array([1.0, 0.9, 0.75])
    return np.ascontiguousarray(sky + lobe, dtype=np.float32)


@dataclasses.dataclass
class Result:
    """What a command-line run gave: as :class:`subprocess.CompletedProcess`."""

    args: list
    returncode: int
    stdout: str
    stderr: str


@contextlib.contextmanager
def _environment(env: dict | None, cwd):
    """``os.environ`` updated with ``env`` and the working folder ``cwd``, restored after."""
    old_env, old_cwd = dict(os.environ), os.getcwd()
    try:
        os.environ.update({k: str(v) for k, v in (env or {}).items()})
        if cwd is not None:
            os.chdir(cwd)
        yield
    finally:
        os.chdir(old_cwd)
        os.environ.clear()
        os.environ.update(old_env)


def run_cli(*args, env=None, cwd=None) -> Result:
    """Run ``shbake ARGS`` in this process (``shbake.cli.main``) and return its exit status and
    output.  The process settings (variant, threads, pixel limit) are read afresh from the
    (updated) environment, as a new process would, and put back afterwards; so are the signal
    handlers main() installs."""
    from shbake import settings
    from shbake.cli import main

    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    before = settings.current()
    with _environment(env, cwd):
        settings.put(settings.from_environment())
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                try:
                    rc = main(argv)
                except SystemExit as e:  # argparse: --help, --version, usage errors
                    rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
                    if e.code is not None and not isinstance(e.code, int):
                        print(e.code, file=sys.stderr)
        finally:
            settings.put(before)
            for s, h in handlers.items():
                signal.signal(s, h)
    return Result(argv, rc, out.getvalue(), err.getvalue())


def run_process(*args, env=None, cwd=None, timeout=PROCESS_TIMEOUT, **kw):
    """Run the command line (``cli.py``) in a fresh process; returns CompletedProcess."""
    e = dict(os.environ)
    e.update(env or {})
    return subprocess.run([sys.executable, os.path.join(ROOT, "cli.py"), *map(str, args)],
                          capture_output=True, text=True, env=e, cwd=cwd, timeout=timeout, **kw)


def emitter_eval(mi, image, dirs):
    """Radiance of Mitsuba's own envmap emitter (to_world = identity) at unit directions (n, 3)."""
    import drjit as dr

    em = mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(np.ascontiguousarray(image, np.float32))})
    d = np.asarray(dirs, np.float32)
    si = dr.zeros(mi.SurfaceInteraction3f, d.shape[0])
    si.wi = mi.Vector3f(-d[:, 0], -d[:, 1], -d[:, 2])  # eval() looks along -wi
    return np.asarray(em.eval(si)).T.astype(np.float64)


def sphere_rule(n):
    """Gauss–Legendre in z × uniform φ: exact for polynomials of degree <= 2n-1 on the sphere.
    Returns unit directions (2n², 3) and their weights (sum 4π)."""
    zn, zw = np.polynomial.legendre.leggauss(n)
    phi = (np.arange(2 * n) + 0.5) * math.pi / n
    z = np.repeat(zn, 2 * n)
    r = np.sqrt(1 - z * z)
    d = np.stack([r * np.tile(np.cos(phi), n), r * np.tile(np.sin(phi), n), z], -1)
    return d, np.repeat(zw, 2 * n) * (math.pi / n)


def brute_force_irradiance(img, normals, n_theta=512, chunk=32):
    """E(n) = ∫ L(ω) max(0, n·ω) dω with L the map's bilinear interpolant (Mitsuba's envmap),
    by the midpoint rule on an n_theta × 2 n_theta grid: independent of the projection, the
    basis and the lights code.  Normals (n, 3) → E (n, 3); a matrix product in chunks."""
    from shbake.conventions import angles_to_dir, latlong_lookup

    normals = np.asarray(normals, float)
    th = (np.arange(n_theta) + 0.5) * math.pi / n_theta
    ph = (np.arange(2 * n_theta) + 0.5) * math.pi / n_theta
    t, p = np.meshgrid(th, ph, indexing="ij")
    d = np.stack(angles_to_dir(t, p), -1).reshape(-1, 3)
    lw = latlong_lookup(img, *d.T).reshape(-1, 3) * (np.sin(t).ravel() * (math.pi / n_theta) ** 2)[:, None]
    out = np.empty((len(normals), 3))
    for k in range(0, len(normals), chunk):
        out[k:k + chunk] = np.maximum(normals[k:k + chunk] @ d.T, 0.0) @ lw
    return out


def sunny(height=128):
    """A sky gradient plus a sun of ~1.2° (σ = 0.02 rad, a few texels at 128 rows) carrying
    most of the irradiance: the case nine terms cannot follow.  Returns (map, sun direction)."""
    from shbake.conventions import latlong_directions

    d = latlong_directions(2 * height, height)
    s = np.array([0.5, 0.55, -0.67])
    s /= np.linalg.norm(s)
    sky = (0.3 + 0.2 * d[..., 1:2]) * np.array([0.55, 0.75, 1.0])
    sun = 3000.0 * np.exp((d @ s - 1.0) / 0.02 ** 2)[..., None] * np.array([1.0, 0.92, 0.8])
    return np.ascontiguousarray(sky + sun, np.float32), s


def interior(height=96):
    """A dim room (floor darker than ceiling) lit by four small lamps of unequal power."""
    from shbake.conventions import latlong_directions

    d = latlong_directions(2 * height, height)
    img = (0.08 + 0.04 * d[..., 1:2]) * np.ones(3)
    lamps = [((0.3, 0.9, 0.2), 60.0), ((-0.6, 0.7, -0.3), 45.0), ((0.7, 0.2, -0.7), 35.0),
             ((-0.2, 0.6, 0.8), 25.0)]
    for s, power in lamps:
        s = np.array(s) / np.linalg.norm(s)
        img = img + power * np.exp((d @ s - 1.0) / 0.03 ** 2)[..., None] * np.array([1.0, 0.85, 0.7])
    return np.ascontiguousarray(img, np.float32)


def sun_over_dark_ground(height=32):
    """A small bright sun over a dark ground (sun_map, σ = 0.08, power 400; the lower half
    × 0.05): the 9-term E rings below zero on the far side."""
    from shbake.conventions import latlong_directions

    img = sun_map(height, sigma=0.08, power=400.0)
    d = latlong_directions(2 * height, height)
    img[d[..., 1] < 0] *= 0.05
    return np.ascontiguousarray(img)


def snippet(path: str, name: str) -> str:
    """The fenced block after ``<!-- snippet: name -->`` in ``path`` (relative to the root)."""
    with open(os.path.join(ROOT, path), encoding="utf-8") as fh:
        text = fh.read()
    found = re.findall(rf"<!-- snippet: {re.escape(name)} -->\n```[\w-]*\n(.*?)^```", text, re.S | re.M)
    assert len(found) == 1, f"{path}: {len(found)} snippets named {name!r}"
    return found[0]

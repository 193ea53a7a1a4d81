"""Mitsuba renders for the ground truth: scene loading with the envmap substituted, the beauty
render in independent passes (so its noise can be measured), and per-pixel normals and albedo
from Mitsuba's own ``aov`` integrator.  For probes (:mod:`shbake.probes`): scenes loaded with
their own integrator (once per worker process, :func:`load_once`), and Mitsuba's own estimate of
irradiance, the probes' independent reference (:func:`measure_irradiance`).

The map a scene is lit by is the array shbake decoded (and projected).  It reaches Mitsuba as
an uncompressed float32 EXR in a temporary folder, which Mitsuba reads back bit for bit
(no chromaticities: it is already linear Rec.709), so both sides see the same pixels even for
files Mitsuba could not read itself (ZSTD).
"""

from __future__ import annotations

import math
import os
import re
import sys
import tempfile

import numpy as np

from . import backend
from .errors import InputError, InternalError, UsageError
from .exr import write_exr
from .reconstruct import as_directions

def scenes_dir() -> str:
    """The folder of shbake's scenes: ``shbake/scenes`` in an installed wheel (package data),
    the repository's ``scenes/`` in a source tree or an editable install."""
    here = os.path.dirname(os.path.abspath(__file__))
    for cand in (os.path.join(here, "scenes"), os.path.join(os.path.dirname(here), "scenes")):
        if os.path.isfile(os.path.join(cand, "sphere.xml")):
            return cand
    raise InternalError(f"shbake's scenes are missing (looked in {here}/scenes and "
                        f"{os.path.dirname(here)}/scenes): a broken installation")


def default_scene() -> str:
    """The default ``compare`` scene: a diffuse sphere (``sphere.xml``)."""
    return os.path.join(scenes_dir(), "sphere.xml")


SCENES = scenes_dir()
DEFAULT_SCENE = default_scene()


def _short(msg: str, limit: int = 200) -> str:
    """Mitsuba's exception text on one line: its last meaningful line, shortened."""
    lines = [ln.strip() for ln in str(msg).splitlines() if ln.strip()]
    text = lines[-1] if lines else type(msg).__name__
    for ln in lines:  # Mitsuba puts the actual error after 'Error while loading ...' lines
        if "rror" in ln and "while" not in ln:
            text = ln
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _unused(msg: str) -> list:
    """The parameters Mitsuba's "Found unused parameters" report names (``  - $name=value``)."""
    if "unused parameters" not in str(msg):
        return []
    return re.findall(r"^\s*-\s*\$(\w+)=", str(msg), flags=re.MULTILINE)


def load_file(path, **params):
    """mi.load_file with substitutions; a missing or broken scene is one InputError line, and
    a scene that lacks a substituted parameter says which."""
    mi = backend.mitsuba()
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputError(f"{path}: no such scene file")
    try:
        return mi.load_file(path, **params)
    except Exception as e:  # Mitsuba raises RuntimeError with a multi-line report
        unused = _unused(e)
        if "envmap" in unused:
            raise InputError(f"{path}: the scene has no $envmap parameter, so the map cannot "
                             f"light it (an <emitter type=\"envmap\"> with <string "
                             f"name=\"filename\" value=\"$envmap\"/>, as scenes/sphere.xml)") from None
        if unused:
            raise InputError(f"{path}: the scene has no "
                             f"{', '.join('$' + n for n in unused)} parameter") from None
        raise InputError(f"{path}: Mitsuba could not load the scene ({_short(e)})") from None


def with_integrator(sc, name: str):
    """``sc``, which must have an integrator: probes trace the scene's own."""
    if sc.integrator() is None:
        raise InputError(f"{name}: the scene has no <integrator> element; probes trace the "
                         f"scene's own integrator (add e.g. <integrator type=\"path\"/>)")
    return sc


def load_traced(scene):
    """(mi.Scene, its name) from a path or an already loaded scene, which must have an
    integrator (:func:`with_integrator`)."""
    if isinstance(scene, (str, os.PathLike)):
        sc, name = load_file(scene), os.fspath(scene)
    else:
        sc, name = scene, getattr(scene, "id", lambda: "scene")()
    return with_integrator(sc, name), name


_LOADED: dict = {}


def load_once(path: str):
    """A scene file (with its integrator) loaded once per process, and again if the file
    changes: what a Dask worker traces many chunks of rays in."""
    st = os.stat(path) if os.path.exists(path) else None
    key = (os.path.realpath(path), st and (st.st_mtime_ns, st.st_size))
    with backend.LOCK:
        if key not in _LOADED:
            _LOADED.clear()
            _LOADED[key] = with_integrator(load_file(path), path)
        return _LOADED[key]


@backend.serialized
def load_scene(path, image: np.ndarray, spp: int, size: int):
    """Load a scene XML with ``$envmap`` = ``image`` (H, W, 3), ``$spp`` and ``$size``."""
    path = os.fspath(path)
    with tempfile.TemporaryDirectory(prefix="shbake-") as tmp:
        env = os.path.join(tmp, "envmap.exr")
        write_exr(env, image, compression="NO")
        scene = load_file(path, envmap=env, spp=str(int(spp)), size=str(int(size)))
    if not scene.emitters():
        raise InputError(f"{path}: the scene has no emitter (it must use $envmap)")
    return scene


def progress_bar(total: int, desc: str, quiet: bool):
    """A tqdm progress bar on a terminal; nothing when quiet or when stderr is not a TTY."""
    if quiet or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="spp", leave=False)


@backend.serialized
def render_passes(scene, spp: int, passes: int, seed: int = 0, quiet: bool = True) -> np.ndarray:
    """``passes`` independent renders (seeds seed, seed+1, ...) of spp/passes samples each.

    Returns (passes, H, W, 4) float32 (RGB, alpha = fraction of samples that hit geometry).
    Their mean is an spp-sample render; their spread measures its Monte-Carlo noise.
    """
    mi = backend.mitsuba()
    if passes < 2 or spp % passes:
        raise UsageError(f"render_passes(): spp ({spp}) must be a multiple of passes ({passes}) >= 2")
    per = spp // passes
    bar = progress_bar(spp, "render", quiet)
    out = []
    for k in range(passes):
        out.append(np.array(mi.render(scene, spp=per, seed=seed + k), dtype=np.float32))
        if bar is not None:
            bar.update(per)
    if bar is not None:
        bar.close()
    return np.stack(out)


@backend.serialized
def render_aov(scene, spp: int = 16, seed: int = 1 << 20):
    """Per-pixel shading normals (H, W, 3, averaged over the pixel) and albedo from Mitsuba."""
    mi = backend.mitsuba()
    integrator = mi.load_dict({"type": "aov", "aovs": "nn:sh_normal,al:albedo"})
    img = np.array(mi.render(scene, integrator=integrator, spp=spp, seed=seed), dtype=np.float64)
    return img[..., 0:3], img[..., 3:6]


@backend.serialized
def measure_irradiance(scene, point, normals, spp: int = 1 << 16, seed: int = 7):
    """Mitsuba's own estimate of E(x, n) = ∫ L(x, ω) max(0, n·ω) dω, with no SH.

    ``spp`` cosine-weighted rays per normal through the scene's integrator (E = π · mean L): the
    independent reference for probes.

    Parameters
    ----------
    scene : str, os.PathLike or mitsuba.Scene
        A scene file or loaded scene.
    point : array_like
        The point (3,).
    normals : array_like
        Unit normals (M, 3) (normalized here).
    spp : int
        Rays per normal.
    seed : int
        Sampler seed.

    Returns
    -------
    tuple of numpy.ndarray
        (E, standard error), each (M, 3).

    Raises
    ------
    InputError
        Zero or non-finite normals, or a scene Mitsuba cannot load.
    """
    mi = backend.mitsuba()
    import drjit as dr

    sc, _ = load_traced(scene)
    ns = as_directions(normals, "measure_irradiance()").reshape(-1, 3)
    k = len(ns)
    n = k * spp
    idx = dr.arange(mi.UInt32, n)
    which = idx // spp
    nx, ny, nz = (mi.Float(np.ascontiguousarray(ns[:, a].astype(np.float32))) for a in range(3))
    normal = mi.Vector3f(dr.gather(mi.Float, nx, which), dr.gather(mi.Float, ny, which),
                         dr.gather(mi.Float, nz, which))
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, n)
    local = mi.warp.square_to_cosine_hemisphere(sampler.next_2d())
    d = mi.Frame3f(normal).to_world(local)
    o = mi.Point3f(*(float(v) for v in np.asarray(point, float).ravel()))
    radiance, _, _ = sc.integrator().sample(sc, sampler, mi.RayDifferential3f(o, d))
    dr.eval(radiance)
    lum = np.stack([np.asarray(radiance[c], dtype=np.float64) for c in range(3)], -1).reshape(k, spp, 3)
    return math.pi * lum.mean(axis=1), math.pi * lum.std(axis=1, ddof=1) / math.sqrt(spp)

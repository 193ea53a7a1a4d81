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
from xml.etree import ElementTree

import numpy as np

from . import backend
from . import gltfscene
from .atomic import reason
from .baking import load as load_environment
from .errors import InputError, InternalError, OutputError, UsageError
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


#: Mitsuba's source-location tags (``[parser.cpp:1718] ``): where in Mitsuba, not in the scene.
_SOURCE_TAG = re.compile(r"\[[\w.-]+\.(?:cpp|h|inl):\d+\]\s*")
#: Mitsuba's location of an error in a scene file: ``At F (line 9, col 6): ``, ``Error while
#: loading F (line 1, col 356): ``, ``While loading F (...): ``.
_WHERE = re.compile(r"(?:At|Error while loading|While loading) (.+?) \((line \d+, col \d+)\):\s*")
#: A stream Mitsuba prints whole (``FileStream[ path = "...", ... ]``): only its path matters.
_STREAM = re.compile(r'\w*Stream\[[^\]]*?path = "([^"]*)"[^\]]*\]', re.S)
#: Mitsuba's words for a file it cannot find.
_NOT_FOUND = ("not found", "No such file")
#: The most missing files a message lists.
MISSING_LISTED = 5

#: The largest sampler seed: Mitsuba's samplers take 32-bit seeds.
SEED_MAX = (1 << 32) - 1


def check_seed(seed, count: int = 1, where: str = "") -> int:
    """A sampler seed for ``count`` consecutive renders (seeds seed .. seed+count-1), each in
    [0, :data:`SEED_MAX`]; else UsageError naming ``seed=``."""
    prefix = f"{where}: " if where else ""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise UsageError(f"{prefix}seed={seed!r} must be an integer in [0, {SEED_MAX}]")
    seed = int(seed)
    if seed < 0 or seed + count - 1 > SEED_MAX:
        span = f" (with {count} renders it takes seeds {seed} to {seed + count - 1})" if count > 1 else ""
        raise UsageError(f"{prefix}seed={seed} must be in [0, {SEED_MAX}]{span}: Mitsuba's "
                         f"sampler seeds are 32-bit")
    return seed
#: The longest scene message kept (a scene with thousands of bad properties is not echoed whole).
MESSAGE_LIMIT = 2000


def missing_files(scene, params: dict | None = None) -> list:
    """The files ``scene`` names (``<string name="filename" value=...>``, ``<include
    filename=...>``; a ``$name`` in them from ``params`` or the scene's ``<default>``) that
    Mitsuba's file resolver does not find, as Mitsuba resolves them: a relative name against the
    scene's folder first.  Each is (the name as the scene gives it, the path looked for first);
    [] for a file that is not XML."""
    scene = os.fspath(scene)
    try:
        root = ElementTree.parse(scene).getroot()
    except (ElementTree.ParseError, OSError, ValueError):
        return []
    values = {d.get("name"): d.get("value") for d in root.iter("default")}
    values.update(params or {})
    folder = os.path.dirname(os.path.abspath(scene))
    mi = backend.mitsuba()
    resolver = mi.FileResolver(mi.file_resolver())
    resolver.prepend(folder)  # what mi.load_file does while it parses the scene
    out = []
    for el in root.iter():
        name = el.get("value") if el.tag == "string" and el.get("name") == "filename" else \
            el.get("filename") if el.tag == "include" else None
        if not name:
            continue
        name = re.sub(r"\$(\w+)", lambda m: str(values.get(m.group(1), m.group(0))), name)
        if "$" in name or os.path.exists(str(resolver.resolve(name))):
            continue
        where = name if os.path.isabs(name) else os.path.join(folder, name)
        if (name, where) not in out:
            out.append((name, where))
    return out


def mitsuba_message(error, scene, replace: dict | None = None,
                    params: dict | None = None) -> str:
    """Mitsuba's error text for ``scene`` on one line, its content whole: Mitsuba's
    source-location tags dropped, the scene's own file named once (the caller names it: a
    location in it is ``line 9, col 6``), a stream shown as its path, ``replace`` (text → what
    to say instead: a temporary file's path → ``$envmap``) applied, its lines joined (a list's
    items after its colon, by commas; other lines by "; ") and any other control character
    escaped (a binary file's bytes that Mitsuba quotes).  Where Mitsuba did not find a file
    (it names a mesh by its base name only), the scene's files that are not there follow, each
    with the path Mitsuba looked for first (:func:`missing_files`, ``params`` substituted)."""
    text = _SOURCE_TAG.sub("", _STREAM.sub(r"\1", str(error)))
    for old, new in (replace or {}).items():
        text = text.replace(old, new)
    text = text.replace(f'Parsing of XML file "{os.fspath(scene)}" failed: ', "invalid XML: ")
    own = os.path.realpath(os.fspath(scene))

    def where(m):
        same = os.path.realpath(m.group(1)) == own or m.group(1) == os.fspath(scene)
        return f"{m.group(2)}: " if same else f"{m.group(1)} ({m.group(2)}): "

    parts, last_where, in_list = [], None, False
    for line in (ln.strip() for ln in text.splitlines()):
        if not line:
            continue
        m = _WHERE.match(line)
        if m:
            here = where(m)
            line = line[m.end():] if here == last_where else here + line[m.end():]
            last_where = here
        item = line.startswith("- ")
        if item:
            line = line[2:].strip()
        sep = "" if not parts else (", " if item and in_list else
                                    " " if parts[-1].endswith(":") else "; ")
        parts.append(sep + line)
        in_list = item
    text = "".join(parts) or type(error).__name__
    missing = missing_files(scene, params) if any(w in text for w in _NOT_FOUND) else []
    if missing:
        listed = [name if name == where else f"{name} (looked for as {where})"
                  for name, where in missing[:MISSING_LISTED]]
        more = len(missing) - MISSING_LISTED
        text += "; not found: " + ", ".join(listed) + (f" and {more} more" if more > 0 else "")
        for old, new in (replace or {}).items():
            text = text.replace(old, new)
    text = "".join(c if c.isprintable() else ascii(c)[1:-1] for c in " ".join(text.split()))
    return text if len(text) <= MESSAGE_LIMIT else text[:MESSAGE_LIMIT - 1] + "…"


def _unused(msg: str) -> list:
    """The parameters Mitsuba's "Found unused parameters" report names (``  - $name=value``)."""
    if "unused parameters" not in str(msg):
        return []
    return re.findall(r"^\s*-\s*\$(\w+)=", str(msg), flags=re.MULTILINE)


#: What a scene must do with each parameter :func:`load_scene` substitutes.
_PARAMETERS = {
    "envmap": ("shbake puts the map into an envmap emitter whose filename is $envmap: "
               "<emitter type=\"envmap\"><string name=\"filename\" value=\"$envmap\"/>"
               "</emitter>, as shbake's scenes/sphere.xml has"),
    "spp": ("compare sets the samples per pixel with it: <integer name=\"sample_count\" "
            "value=\"$spp\"/> in the sensor's sampler, as shbake's scenes/sphere.xml has"),
    "size": ("compare sets the image size with it: <integer name=\"width\" value=\"$size\"/> "
             "and <integer name=\"height\" value=\"$size\"/> in the film, as shbake's "
             "scenes/sphere.xml has"),
}


def load_file(path, replace: dict | None = None, **params):
    """mi.load_file with substitutions; a missing or broken scene is one InputError line naming
    the scene and what is wrong (Mitsuba's whole message: :func:`mitsuba_message`, with
    ``replace`` applied), and a scene that lacks a substituted parameter says which and what
    the scene must do with it."""
    mi = backend.mitsuba()
    path = os.fspath(path)
    if os.path.isdir(path):
        raise InputError(f"{path}: a folder, not a scene file")
    if not os.path.isfile(path):
        raise InputError(f"{path}: no such scene file")
    try:
        return mi.load_file(path, **params)
    except Exception as e:  # Mitsuba raises RuntimeError with a multi-line report
        unused = _unused(e)
        if unused:
            first = "envmap" if "envmap" in unused else unused[0]
            listed = [f"${n}" for n in unused]
            names = (", ".join(listed[:-1]) + " and " + listed[-1] + " parameters"
                     if len(listed) > 1 else listed[0] + " parameter")
            why = _PARAMETERS.get(first, "it is substituted at load time")
            raise InputError(f"{path}: the scene has no {names}; {why}") from None
        text = mitsuba_message(e, path, replace, params)
        if not params and "undefined parameter" in text:
            text += ("; this command loads the scene as it is, so give each $parameter a "
                     "default: <default name=\"NAME\" value=\"...\"/>")
        raise InputError(f"{path}: Mitsuba could not load the scene ({text})") from None


def with_integrator(sc, name: str):
    """``sc``, which must have an integrator: probes trace the scene's own."""
    if sc.integrator() is None:
        raise InputError(f"{name}: the scene has no <integrator> element; probes trace the "
                         f"scene's own integrator (add e.g. <integrator type=\"path\"/>)")
    return sc


def environment_image(env, where: str) -> np.ndarray:
    """The (H, W, 3) pixels of ``env`` (a lat-long map's path or array) for a glTF scene's
    envmap emitter; another layout is refused (Mitsuba's envmap is lat-long)."""
    e = load_environment(env)
    if e.model != "latlong":
        raise InputError(f"{e.source.path or where}: a glTF scene's environment is Mitsuba's "
                         f"envmap, which is lat-long; this is a {e.layout} map (convert it to "
                         f"latlong first)")
    return e.image


def load_path(path, env=None, max_depth=None):
    """A scene file with its integrator: a glTF 2.0 file (:func:`shbake.gltfscene.is_gltf`)
    built with the map ``env`` and a path integrator of ``max_depth``, or a Mitsuba XML scene
    as it is (which has its own emitters and integrator: ``env`` and ``max_depth`` are refused
    with it)."""
    path = os.fspath(path)
    if gltfscene.is_gltf(path):
        depth = gltfscene.DEFAULT_MAX_DEPTH if max_depth is None else max_depth
        gltfscene.check_max_depth(depth, path)
        image = None if env is None else environment_image(env, "env")
        return gltfscene.load_gltf(path, env_image=image, max_depth=depth)
    for name, value in (("env", env), ("max_depth", max_depth)):
        if value is not None:
            raise UsageError(f"{path}: {name}= is for glTF scenes; a Mitsuba XML scene has its "
                             f"own emitters and <integrator>")
    return with_integrator(load_file(path), path)


def load_traced(scene, env=None, max_depth=None):
    """(mi.Scene, its name) from a path (:func:`load_path`: XML or glTF, ``env`` and
    ``max_depth`` for glTF) or an already loaded scene, which must have an integrator
    (:func:`with_integrator`)."""
    if isinstance(scene, (str, os.PathLike)):
        return load_path(scene, env, max_depth), os.fspath(scene)
    for name, value in (("env", env), ("max_depth", max_depth)):
        if value is not None:
            raise UsageError(f"{name}= is for glTF scene files, not an already loaded scene")
    sc, name = scene, getattr(scene, "id", lambda: "scene")()
    return with_integrator(sc, name), name


_LOADED: dict = {}


def load_once(spec):
    """A scene file (with its integrator) loaded once per process, and again if the file
    changes: what a Dask worker traces many chunks of rays in.  ``spec`` is a path, or
    (path, env, max_depth) for a glTF scene (:func:`load_path`)."""
    path, env, depth = (spec, None, None) if isinstance(spec, (str, os.PathLike)) else spec
    path = os.fspath(path)

    def stamp(p):
        if not isinstance(p, (str, os.PathLike)) or not os.path.exists(p):
            return None
        st = os.stat(p)
        return os.path.realpath(p), st.st_mtime_ns, st.st_size

    key = (stamp(path) or path, stamp(env) if env is not None else None, depth)
    with backend.LOCK:
        if key not in _LOADED:
            _LOADED.clear()
            _LOADED[key] = load_path(path, env, depth)
        return _LOADED[key]


@backend.serialized
def load_scene(path, image: np.ndarray, spp: int, size: int):
    """Load a scene XML with ``$envmap`` = ``image`` (H, W, 3), ``$spp`` and ``$size``.

    The map reaches Mitsuba as a temporary EXR; no message names it (a scene that misuses
    ``$envmap`` is told so), and a scene whose environment is not an envmap emitter reading it
    is refused: the map would not light it.  A glTF 2.0 file (:func:`shbake.gltfscene.is_gltf`)
    is built with ``image`` as its envmap emitter and its first perspective camera as the
    sensor (:func:`shbake.gltfscene.load_gltf`).

    Raises
    ------
    InputError
        The scene cannot be loaded, lacks a parameter, or does not light itself with the map.
    OutputError
        The temporary map cannot be written (a full temporary folder).
    """
    path = os.fspath(path)
    if gltfscene.is_gltf(path):  # the map is its envmap emitter, the camera its first one
        return gltfscene.load_gltf(path, env_image=image, spp=int(spp), size=int(size))
    with tempfile.TemporaryDirectory(prefix="shbake-") as tmp:
        # a name of its own, so that the environment emitter can be seen to read this file
        env = os.path.join(tmp, os.path.basename(tmp) + ".exr")
        try:
            write_exr(env, image, compression="NO")
        except OutputError as e:
            raise OutputError(f"cannot write the map Mitsuba reads into the temporary folder "
                              f"{os.path.dirname(tmp)} ({reason(e)}); free space there or set "
                              f"TMPDIR to another folder") from None
        said = {env: "$envmap", tmp: "$envmap's folder", os.path.basename(env): "$envmap"}
        scene = load_file(path, replace=said, envmap=env, spp=str(int(spp)), size=str(int(size)))
    what = _not_lit_by(scene.environment(), os.path.basename(env))
    if what:
        raise InputError(f"{path}: the scene {what}, so the map does not light it; "
                         f"{_PARAMETERS['envmap']}")
    return scene


def _not_lit_by(emitter, filename: str) -> str | None:
    """What keeps the environment ``emitter`` from being the map in file ``filename`` (None if
    it is): none, another kind, or an envmap emitter that Mitsuba shows reading another file."""
    if emitter is None:
        return "has no environment emitter"
    kind = emitter.class_name()
    if kind != "EnvironmentMapEmitter":
        return f"has a {kind} environment"
    shown = str(emitter)  # EnvironmentMapEmitter[ filename = "name.exr", ... ]
    if 'filename = "' in shown and f'filename = "{filename}"' not in shown:
        return "has an envmap emitter that reads another file"
    return None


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

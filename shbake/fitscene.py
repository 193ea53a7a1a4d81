"""The scene :func:`shbake.fit.fit` renders under each basis map: "the scene lit by this
environment image (H, W, 3)", from a Mitsuba XML file or a glTF 2.0 file.

* **Mitsuba XML**: the file as it is, its envmap emitter reading ``$envmap`` (the map reaches
  Mitsuba as a temporary EXR), its own integrator and sensors (one per image, each of its
  image's size).  Its source is the path itself, rendered by ``shbake.fit._render``;
  ``max_depth=`` is refused (the XML's ``<integrator>`` decides, as for probes).
* **glTF 2.0** (:mod:`shbake.gltfscene`): the file's geometry, materials and punctual lights,
  the map as its envmap emitter (``load_gltf``'s ``env_image``: no file), Mitsuba's ``path``
  integrator of ``max_depth`` (default :data:`shbake.gltfscene.DEFAULT_MAX_DEPTH`), and
  every camera of the default scene, in the node traversal order of
  :func:`shbake.gltfscene.cameras` (depth first, pre-order, the scene's root nodes and each
  node's children in their listed order), one sensor per image in that order.  A glTF
  camera has no resolution: each sensor's film is its image's size, and a camera's
  ``aspectRatio``, when given, must agree with its image's width / height within
  :data:`ASPECT_TOLERANCE`.  ``yfov`` is the vertical field of view.  An orthographic camera
  is refused by name (a skipped one would pair the images with the wrong cameras).  The
  environment is not hidden: a pixel that sees it directly measures the map itself, and is
  fitted like any other (``mask=`` leaves out a photograph's background that is not the
  distant environment).
"""

from __future__ import annotations

import os
import warnings

import numpy as np

from . import gltfscene
from .errors import InputError, UsageError

#: A glTF camera's aspectRatio and its image's width / height agree within this fraction.
ASPECT_TOLERANCE = 0.01


class GltfScene:
    """A glTF file as the fit's scene: :meth:`load` gives it lit by a map, for
    ``shbake.fit._render`` to render; ``str()`` is the file's path (what messages name)."""

    def __init__(self, path: str, films, max_depth: int):
        self.path, self.films, self.max_depth = path, [tuple(f) for f in films], max_depth
        self._loaded = 0

    def __str__(self) -> str:
        return self.path

    def load(self, image: np.ndarray, spp: int):
        """The scene lit by ``image``: the file's unsupported features are warned of at the
        first load only (a fit loads it once per basis map)."""
        with warnings.catch_warnings():
            if self._loaded:
                warnings.simplefilter("ignore", gltfscene.GltfUnsupportedWarning)
            sc = gltfscene.load_gltf(self.path, env_image=image, max_depth=self.max_depth,
                                     spp=max(1, int(spp)), films=self.films)
        self._loaded += 1
        return sc


def scene_source(scene: str, pix, names, max_depth=None):
    """What :func:`shbake.fit.fit` renders: the path of an XML scene (``max_depth`` refused),
    or a :class:`GltfScene` whose cameras are checked against the images ``pix`` (their
    ``names``) before any render.

    Raises
    ------
    UsageError
        ``max_depth`` with an XML scene, a bad ``max_depth``, or a number of images that is not
        the glTF scene's number of cameras.
    InputError
        A glTF scene without a perspective camera, with an orthographic one, or a camera whose
        aspectRatio is not its image's.
    """
    if not gltfscene.is_gltf(scene):
        if max_depth is not None:
            raise UsageError(f"{scene}: max_depth= is for glTF scenes; a Mitsuba XML scene has "
                             f"its own emitters and <integrator>")
        return scene
    depth = gltfscene.check_max_depth(gltfscene.DEFAULT_MAX_DEPTH if max_depth is None
                                      else max_depth, "fit()")
    cams = gltfscene.cameras(scene)
    other = [c for c in cams if c.type != "perspective"]
    if other:
        c = other[0]
        raise InputError(f"{scene}: cameras[{c.index}] (nodes[{c.node}]) is {c.type}; fit "
                         f"renders perspective cameras only (an orthographic camera is not "
                         f"supported)")
    if not cams:
        raise InputError(f"{scene}: the scene has no perspective camera; fit renders each "
                         f"image through its camera (one perspective camera per image)")
    if len(cams) != len(pix):
        raise UsageError(f"{scene}: the scene has {len(cams)} camera(s) and images= has "
                         f"{len(pix)}: give one image per camera, in the scene's node order")
    for k, (c, px, name) in enumerate(zip(cams, pix, names)):
        h, w = px.shape[:2]
        if c.aspect_ratio is not None and abs(c.aspect_ratio / (w / h) - 1) > ASPECT_TOLERANCE:
            raise InputError(f"{name}: its width/height {w}x{h} = {w / h:.4g} is not the "
                             f"aspectRatio {c.aspect_ratio:.4g} of {scene}'s camera {k} "
                             f"(cameras[{c.index}], nodes[{c.node}]), within "
                             f"{ASPECT_TOLERANCE:.0%}")
    return GltfScene(os.fspath(scene), [(px.shape[1], px.shape[0]) for px in pix], depth)

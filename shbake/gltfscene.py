"""glTF 2.0 scenes (``.gltf`` JSON with its buffers, or ``.glb``) as Mitsuba scenes for probes,
grids and ``compare``: the document is read by pygltflib, the scene is built as a Python dict
for ``mi.load_dict`` with every mesh an in-memory ``mi.Mesh``.

What each part of the file becomes, and the specifications it follows (glTF 2.0,
https://registry.khronos.org/glTF/specs/2.0/glTF-2.0.html; Mitsuba 3.9.1's plugin reference,
https://mitsuba.readthedocs.io/en/latest/src/generated/plugins_bsdfs.html and
``plugins_emitters.html``):

* **Coordinates** (glTF §3.4 "Coordinate System and Units"): glTF is right-handed, +Y up, in
  metres; Mitsuba's world (shbake's frame ``mitsuba-world-y-up``) is right-handed and +Y up too,
  so positions are used unchanged, in metres.
* **Nodes** (§3.5.2 "Transformations", §3.5.3 "Node Hierarchy"): the default scene's node
  hierarchy, each node's local transform its ``matrix`` (column-major) or T·R·S (rotation a unit
  quaternion x, y, z, w), a child's global transform its parent's times its own.  Vertex
  positions are transformed on the CPU, normals by the inverse transpose (renormalized); where
  a node's global determinant is negative the triangles' order is reversed, as §3.7.2.1 says
  the winding is.
* **Meshes** (§3.7.2 "Meshes", §3.6.2 "Accessors"): triangle primitives (mode 4, and strips and
  fans turned into triangles) with POSITION, NORMAL (without it, Mitsuba's flat face normals,
  which is what §3.7.2.1 asks for) and TEXCOORD_0 (glTF's UV origin is the image's top left,
  which is Mitsuba's ``bitmap`` uv (0, 0) too: used unchanged).  Accessors are bounds-checked
  against their buffer views and buffers, indices against the vertex count.
* **Materials** (§3.9.2 "Metallic-Roughness Material", §3.9.6 "Default Material") become
  Mitsuba's ``principled`` BSDF: ``base_color`` = baseColorFactor (RGB) × baseColorTexture
  (sRGB-decoded to linear as §3.8.4 / §3.9.2 say the base colour texture is), ``metallic`` and
  ``roughness`` = their factors × metallicRoughnessTexture's B and G channels (linear), and
  Mitsuba's ``specular`` left at 0.5, which is F0 = 0.08 · 0.5 = 0.04, glTF's dielectric F0
  (IOR 1.5).  Both use alpha = roughness² for the GGX lobe.  **Approximated**: Mitsuba's
  principled is Disney's BRDF, whose diffuse lobe is Burley's (retro-reflection at grazing
  angles) rather than glTF's Lambertian, and its Fresnel blend between the diffuse and
  specular lobes differs from glTF's ``fresnel_mix`` (Appendix B); base colour alpha is
  dropped.  ``doubleSided`` (§3.9.5) wraps the BSDF in Mitsuba's ``twosided``; otherwise the
  back side is black (Mitsuba's BSDFs are one-sided), which is what a glTF viewer's culled back
  faces come closest to.
* **Emission** (§3.9.3 "Additional Textures": emissiveFactor × emissiveTexture, sRGB;
  KHR_materials_emissive_strength: × emissiveStrength, in cd/m² "for implementations where a
  physical light unit is needed") becomes an ``area`` emitter (one-sided, on the front face) of
  radiance emissive / :data:`LUMENS_PER_WATT`.
* **Lights** (KHR_lights_punctual: point and spot ``intensity`` in candela, directional in lux;
  the light shines along the node's −Z; ``color`` linear RGB, a per-channel multiplier) become
  Mitsuba's ``point`` (``intensity``, W/sr), ``spot`` (``intensity`` at the centre, W/sr;
  ``cutoff_angle`` = outerConeAngle, ``beam_width`` = innerConeAngle, in degrees) and
  ``directional`` (``irradiance``, W/m²; ``direction`` the direction light travels).
* **Units.** glTF leaves the photometric-to-radiometric step to the renderer.  shbake uses one
  constant for every light in the file, the luminous efficacy of 555 nm light: 1 W = 683 lm
  (:data:`LUMENS_PER_WATT`), applied per RGB channel, so 683 cd of white light is
  Mitsuba's ``intensity`` 1 and 683 nits of emissive is ``radiance`` 1.  An environment
  (``env=``) is in its map's own units, as everywhere in shbake.  **Approximated**: the spot's
  falloff between the cones is Mitsuba's (linear in angle), not the extension's suggested
  smooth curve in cosine; a point or spot light's ``range`` is not applied (the inverse-square
  law goes on to infinity).
* **Environment**: ``env=`` (a lat-long map, any format shbake reads) becomes an ``envmap``
  emitter with ``to_world`` = identity (shbake's frame).  EXT_lights_image_based is refused by
  name: give the map as ``env=``.
* **Integrator**: probes trace the scene's integrator, and a glTF file has none, so the scene
  gets Mitsuba's ``path`` integrator with ``max_depth`` = :data:`DEFAULT_MAX_DEPTH` unless
  ``max_depth=`` is given.
* **Cameras** (§3.10 "Cameras") are met in the **node traversal order**: depth first,
  pre-order, from the default scene's ``nodes`` in their listed order, a node before its
  children and the children in the order of its ``children`` list (without a scene, every root
  node in index order); a node's camera comes in where its node is met.  :func:`cameras`
  lists them so.  ``compare`` renders the first perspective camera (square, its ``size``);
  ``fit`` renders every one, each a sensor whose film is its image's size (``films=``; glTF
  cameras have no resolution), and refuses orthographic ones (:func:`cameras`).  A
  perspective camera becomes Mitsuba's ``perspective`` sensor with ``fov`` = ``yfov`` on
  ``fov_axis`` y (glTF's yfov is vertical), ``near_clip`` = ``znear`` (``zfar`` is not used)
  and the node's transform; glTF's camera looks along −Z with +X right, Mitsuba's along +Z
  with +X left, so its ``to_world`` is the node's times diag(−1, 1, −1).

Everything else that a file holds and that changes what it looks like (other material
extensions, normal and occlusion textures, KHR_texture_transform, alpha modes, vertex colours,
skins, morph targets, animations, cameras for probes, point and line primitives, other scenes,
a light's range, …) is named in **one** :class:`GltfUnsupportedWarning` line with its count, never
dropped silently.  A required extension shbake does not read (§3.12: the file must then not
be loaded) is refused.
"""

from __future__ import annotations

import base64
import dataclasses
import io
import json
import math
import os
import urllib.parse
import warnings
from collections import Counter

import numpy as np

from . import backend
from .errors import InputError, UsageError
from .settings import check_pixels

#: Lumens per watt: glTF's photometric light units → Mitsuba's radiometric ones (module docs).
LUMENS_PER_WATT = 683.0
#: The path integrator's ``max_depth`` for a glTF scene (a file has no integrator of its own).
DEFAULT_MAX_DEPTH = 8
#: The largest glTF file (JSON or GLB) read whole.
MAX_FILE_BYTES = 1 << 31

#: Extensions shbake reads; a required extension not in this set refuses the file (§3.12).
READ_EXTENSIONS = ("KHR_lights_punctual", "KHR_materials_emissive_strength",
                   "KHR_mesh_quantization")

_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32,
               5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_WRAP = {10497: "repeat", 33648: "mirror", 33071: "clamp"}
_MODES = {0: "points", 1: "lines", 2: "line loops", 3: "line strips"}


class GltfUnsupportedWarning(UserWarning):
    """A glTF scene holds features shbake does not render (named, with counts, in one line)."""


def is_gltf(path) -> bool:
    """Whether ``path`` is to be read as glTF: by its content, a GLB's magic ``glTF`` or JSON
    (its first character ``{``, which no Mitsuba XML scene has; its ``asset.version`` is checked
    when it is read); by its name, ``.gltf`` or ``.glb`` whatever it holds, so that a broken
    file is told what a glTF file must be, not what XML must be."""
    if os.fspath(path).lower().endswith((".gltf", ".glb")):
        return True
    try:
        with open(path, "rb") as fh:
            head = fh.read(64)
    except OSError:
        return False
    return head[:4] == b"glTF" or head.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(b"{")


# ---------------------------------------------------------------------------------------------
# the document and its bytes


class _Doc:
    """A parsed glTF document with its buffers' bytes, and the file it came from."""

    def __init__(self, path: str):
        import pygltflib

        self.path = path
        self.folder = os.path.dirname(os.path.abspath(path))
        with open(path, "rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
        if len(data) > MAX_FILE_BYTES:
            raise InputError(f"{path}: over {MAX_FILE_BYTES} bytes, more than shbake reads")
        blob = None
        if data[:4] == b"glTF":
            text, blob = self._glb_chunks(data)
        else:
            try:
                text = data.decode("utf-8-sig")
            except UnicodeDecodeError as e:
                raise InputError(f"{path}: not a glTF file (not UTF-8 JSON: {e.reason} at byte "
                                 f"{e.start})") from None
        try:
            raw = json.loads(text)
        except ValueError as e:
            raise InputError(f"{path}: not a glTF file (invalid JSON: {e})") from None
        if not isinstance(raw, dict) or not isinstance(raw.get("asset"), dict):
            raise InputError(f"{path}: not a glTF file (no asset object)")
        version = str(raw["asset"].get("version"))
        if version != "2.0":
            raise InputError(f"{path}: glTF version {version!r}; shbake reads glTF 2.0")
        self.raw = raw
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self.gltf = pygltflib.GLTF2.gltf_from_json(text)
        except Exception as e:  # pygltflib (dataclasses-json) raises whatever the field did
            raise InputError(f"{path}: not a valid glTF document ({type(e).__name__}: "
                             f"{' '.join(str(e).split())[:300]})") from None
        self.blob = blob
        self._buffers: dict = {}

    def _glb_chunks(self, data: bytes):
        """(JSON text, BIN chunk or None) of a GLB file, every length checked (glTF §4.4)."""
        path = self.path
        if len(data) < 20:
            raise InputError(f"{path}: truncated GLB ({len(data)} bytes, shorter than its headers)")
        version, length = np.frombuffer(data[4:12], "<u4")
        if version != 2:
            raise InputError(f"{path}: GLB container version {version}; shbake reads version 2")
        if length > len(data):
            raise InputError(f"{path}: truncated GLB (its header says {length} bytes, the file "
                             f"has {len(data)})")
        chunks, at = [], 12
        while at < length:
            if at + 8 > length:
                raise InputError(f"{path}: truncated GLB (a chunk header at byte {at} runs past "
                                 f"the end)")
            size, kind = np.frombuffer(data[at:at + 8], "<u4")
            if at + 8 + size > length:
                raise InputError(f"{path}: truncated GLB (chunk {len(chunks)} of {size} bytes at "
                                 f"byte {at} runs past the end at {length})")
            chunks.append((int(kind), data[at + 8:at + 8 + size]))
            at += 8 + int(size)
        if not chunks or chunks[0][0] != 0x4E4F534A:
            raise InputError(f"{path}: not a valid GLB (its first chunk is not JSON)")
        bins = [c for k, c in chunks[1:] if k == 0x004E4942]
        try:
            text = chunks[0][1].decode("utf-8").rstrip(" \x00")
        except UnicodeDecodeError:
            raise InputError(f"{path}: not a valid GLB (its JSON chunk is not UTF-8)") from None
        return text, (bins[0] if bins else None)

    def _list(self, name: str) -> list:
        return getattr(self.gltf, name) or []

    def item(self, name: str, index, what: str):
        """``gltf.<name>[index]``, or InputError naming ``what`` and the bad index."""
        items = self._list(name)
        if not isinstance(index, int) or isinstance(index, bool) or not 0 <= index < len(items):
            raise InputError(f"{self.path}: {what} refers to {name}[{index}], but the file has "
                             f"{len(items)}")
        return items[index]

    def uri_bytes(self, uri: str, what: str) -> bytes:
        """The bytes of a data: URI or of a file relative to the glTF's folder (§3.6.1.1)."""
        if uri.startswith("data:"):
            head, _, payload = uri.partition(",")
            if not head.endswith(";base64"):
                raise InputError(f"{self.path}: {what} is a data URI that is not base64")
            try:
                return base64.b64decode(payload, validate=True)
            except ValueError:
                raise InputError(f"{self.path}: {what} is a data URI with invalid base64") from None
        name = urllib.parse.unquote(uri)
        full = os.path.join(self.folder, name)
        try:
            with open(full, "rb") as fh:
                return fh.read(MAX_FILE_BYTES + 1)
        except FileNotFoundError:
            raise InputError(f"{self.path}: {what} {name!r} not found (looked for {full})") from None
        except OSError as e:
            raise InputError(f"{self.path}: {what} {name!r} cannot be read "
                             f"({e.strerror or e})") from None

    def buffer(self, index: int) -> bytes:
        if index not in self._buffers:
            buf = self.item("buffers", index, f"a buffer view")
            if buf.uri is None:
                if index != 0 or self.blob is None:
                    raise InputError(f"{self.path}: buffers[{index}] has no uri and the file has "
                                     f"no GLB binary chunk")
                data = self.blob
            else:
                data = self.uri_bytes(buf.uri, f"buffers[{index}]'s file")
            need = buf.byteLength or 0
            if len(data) < need:
                raise InputError(f"{self.path}: buffers[{index}] has {len(data)} bytes, fewer than "
                                 f"its byteLength {need} (a truncated file)")
            self._buffers[index] = data
        return self._buffers[index]

    def view(self, index: int, what: str) -> tuple:
        """(bytes of the buffer view, its byteStride or None)."""
        v = self.item("bufferViews", index, what)
        data = self.buffer(v.buffer)
        off, size = v.byteOffset or 0, v.byteLength or 0
        if off < 0 or size < 0 or off + size > len(data):
            raise InputError(f"{self.path}: bufferViews[{index}] (bytes {off}..{off + size}) runs "
                             f"past the end of buffers[{v.buffer}] ({len(data)} bytes)")
        return data[off:off + size], v.byteStride

    def accessor(self, index: int, what: str, width: tuple = (), floats: bool = True) -> np.ndarray:
        """Accessor ``index`` decoded (§3.6.2): (count, width) float64 (normalized integers
        scaled as §3.11 says), or integers with ``floats=False``; its bounds, type and values
        checked."""
        a = self.item("accessors", index, what)
        name = f"accessors[{index}] ({what})"
        if a.sparse is not None:
            raise InputError(f"{self.path}: {name} is a sparse accessor, which shbake does not "
                             f"read")
        dtype = _COMPONENTS.get(a.componentType)
        n = _WIDTH.get(a.type)
        if dtype is None or n is None:
            raise InputError(f"{self.path}: {name} has componentType {a.componentType} and type "
                             f"{a.type!r}, not a glTF 2.0 accessor format")
        if width and n not in width:
            raise InputError(f"{self.path}: {name} is {a.type}, not "
                             f"{' or '.join(k for k, v in _WIDTH.items() if v in width)}")
        count = a.count
        if not isinstance(count, int) or count < 0:
            raise InputError(f"{self.path}: {name} has count {count!r}")
        item = np.dtype(dtype).itemsize * n
        if a.bufferView is None:
            out = np.zeros((count, n), dtype)
        else:
            data, stride = self.view(a.bufferView, name)
            stride = stride or item
            off = a.byteOffset or 0
            end = off + (stride * (count - 1) + item if count else 0)
            if off < 0 or end > len(data):
                raise InputError(f"{self.path}: {name} reads bytes {off}..{end} of a buffer "
                                 f"view of {len(data)} bytes (count {count}, stride {stride})")
            out = np.ndarray((count, n), dtype=np.dtype(dtype).newbyteorder("<"),
                             buffer=data, offset=off, strides=(stride, np.dtype(dtype).itemsize))
        if not floats:
            return out.astype(np.int64)
        v = out.astype(np.float64)
        if a.normalized and dtype is not np.float32:
            info = np.iinfo(dtype)
            v = np.maximum(v / info.max, -1.0)
        if not np.all(np.isfinite(v)):
            raise InputError(f"{self.path}: {name} holds NaN or infinite values")
        return v


# ---------------------------------------------------------------------------------------------
# transforms


def _quat_matrix(q) -> np.ndarray:
    x, y, z, w = (float(c) for c in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0:
        return np.eye(3)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def local_matrix(node) -> np.ndarray:
    """A node's local 4×4 transform (§3.5.2): its column-major ``matrix``, or T·R·S."""
    if node.matrix is not None:
        m = np.asarray(node.matrix, np.float64)
        if m.shape != (16,) or not np.all(np.isfinite(m)):
            raise ValueError("matrix must be 16 finite numbers")
        return m.reshape(4, 4).T  # column-major
    t = np.asarray(node.translation if node.translation is not None else (0, 0, 0), np.float64)
    r = node.rotation if node.rotation is not None else (0, 0, 0, 1)
    s = np.asarray(node.scale if node.scale is not None else (1, 1, 1), np.float64)
    if t.shape != (3,) or len(r) != 4 or s.shape != (3,) or not (
            np.all(np.isfinite(t)) and np.all(np.isfinite(np.asarray(r, float))) and np.all(np.isfinite(s))):
        raise ValueError("translation, rotation and scale must be 3, 4 and 3 finite numbers")
    m = np.eye(4)
    m[:3, :3] = _quat_matrix(r) * s[None, :]
    m[:3, 3] = t
    return m


# ---------------------------------------------------------------------------------------------
# textures


def _image_pixels(doc: _Doc, tex_index: int, what: str, srgb: bool) -> tuple:
    """((H, W, 3) float32 linear pixels, Mitsuba wrap mode) of a texture: PNG or JPEG, decoded
    by Pillow, sRGB-decoded (IEC 61966-2-1) where ``srgb``; its size checked before decoding."""
    from PIL import Image

    tex = doc.item("textures", tex_index, what)
    if tex.source is None:
        raise InputError(f"{doc.path}: textures[{tex_index}] ({what}) has no source image")
    img = doc.item("images", tex.source, f"textures[{tex_index}]")
    label = f"images[{tex.source}] ({what})"
    if img.uri is not None:
        data = doc.uri_bytes(img.uri, f"{label}'s file")
    elif img.bufferView is not None:
        data, _ = doc.view(img.bufferView, label)
    else:
        raise InputError(f"{doc.path}: {label} has neither a uri nor a bufferView")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            im = Image.open(io.BytesIO(data))
            if im.format not in ("PNG", "JPEG"):
                raise InputError(f"{doc.path}: {label} is {im.format or 'not an image'}; glTF "
                                 f"2.0 textures are PNG or JPEG")
            check_pixels(im.width * im.height, f"{doc.path}: {label}, {im.width}x{im.height}")
            px = np.asarray(im.convert("RGB"), np.float32) / 255.0
    except (OSError, SyntaxError, ValueError) as e:
        if isinstance(e, (InputError, UsageError)):
            raise
        raise InputError(f"{doc.path}: {label} cannot be decoded ({' '.join(str(e).split())})") from None
    if srgb:
        px = np.where(px <= 0.04045, px / 12.92, ((px + 0.055) / 1.055) ** 2.4).astype(np.float32)
    wrap = "repeat"
    if tex.sampler is not None:
        smp = doc.item("samplers", tex.sampler, f"textures[{tex_index}]")
        ws, wt = smp.wrapS or 10497, smp.wrapT or 10497
        wrap = _WRAP.get(ws, "repeat") if ws == wt else "mixed"
    return px, wrap


def _bitmap(pixels: np.ndarray, wrap: str) -> dict:
    mi = backend.mitsuba()
    return {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(pixels, np.float32)),
            "raw": True, "wrap_mode": "repeat" if wrap == "mixed" else wrap}


# ---------------------------------------------------------------------------------------------
# the scene


class _Builder:
    def __init__(self, doc: _Doc):
        self.doc = doc
        self.unsupported: Counter = Counter()
        self.materials: dict = {}
        self.objects: dict = {}
        self.cameras: list = []  # (camera index, world transform, node index), as met
        self.geometry = True  # False: walk the hierarchy for its cameras only

    def skip(self, what: str, n: int = 1):
        self.unsupported[what] += n

    # materials ------------------------------------------------------------------------------
    def _texinfo(self, info, what: str):
        if info is None:
            return None
        if getattr(info, "texCoord", 0) not in (0, None):
            self.skip(f"{what} on texCoord {info.texCoord}")
            return None
        for ext in (info.extensions or {}):
            self.skip(ext)
        return info.index

    def material(self, index):
        """(BSDF dict, area emitter dict or None) for material ``index`` (None: the default
        material of §3.9.6)."""
        if index in self.materials:
            return self.materials[index]
        doc = self.doc
        m = None if index is None else doc.item("materials", index, "a mesh primitive")
        pbr = m.pbrMetallicRoughness if m is not None else None
        base = list(pbr.baseColorFactor) if pbr and pbr.baseColorFactor else [1, 1, 1, 1]
        metal = 1.0 if not pbr or pbr.metallicFactor is None else float(pbr.metallicFactor)
        rough = 1.0 if not pbr or pbr.roughnessFactor is None else float(pbr.roughnessFactor)
        if len(base) != 4 or not all(np.isfinite(base)):
            raise InputError(f"{doc.path}: materials[{index}] has a baseColorFactor that is not "
                             f"4 finite numbers")
        bsdf = {"type": "principled", "metallic": metal, "roughness": rough}
        tex = self._texinfo(pbr.baseColorTexture, "baseColorTexture") if pbr else None
        if tex is not None:
            px, wrap = _image_pixels(doc, tex, f"materials[{index}] baseColorTexture", srgb=True)
            bsdf["base_color"] = _bitmap(px * np.float32(base[:3]), wrap)
            if wrap == "mixed":
                self.skip("different wrapS and wrapT")
        else:
            bsdf["base_color"] = {"type": "rgb", "value": [float(c) for c in base[:3]]}
        tex = self._texinfo(pbr.metallicRoughnessTexture, "metallicRoughnessTexture") if pbr else None
        if tex is not None:
            px, wrap = _image_pixels(doc, tex, f"materials[{index}] metallicRoughnessTexture",
                                     srgb=False)
            bsdf["roughness"] = _bitmap(px[..., 1:2] * np.float32(rough), wrap)
            bsdf["metallic"] = _bitmap(px[..., 2:3] * np.float32(metal), wrap)
        emitter = None
        if m is not None:
            for name, what in (("normalTexture", "normalTexture"),
                               ("occlusionTexture", "occlusionTexture")):
                if getattr(m, name) is not None:
                    self.skip(what)
            if (m.alphaMode or "OPAQUE") != "OPAQUE":
                self.skip(f"alphaMode {m.alphaMode}")
            strength = 1.0
            for ext, body in (m.extensions or {}).items():
                if ext == "KHR_materials_emissive_strength":
                    strength = float((body or {}).get("emissiveStrength", 1.0))
                else:
                    self.skip(ext)
            factor = np.asarray(m.emissiveFactor if m.emissiveFactor is not None else (0, 0, 0),
                                np.float64)
            scale = factor * strength / LUMENS_PER_WATT
            etex = self._texinfo(m.emissiveTexture, "emissiveTexture")
            if np.any(scale > 0):
                if etex is not None:
                    px, wrap = _image_pixels(doc, etex, f"materials[{index}] emissiveTexture",
                                             srgb=True)
                    emitter = {"type": "area", "radiance": _bitmap(px * np.float32(scale), wrap)}
                else:
                    emitter = {"type": "area",
                               "radiance": {"type": "rgb", "value": [float(c) for c in scale]}}
            if m.doubleSided:
                bsdf = {"type": "twosided", "material": bsdf}
        mi = backend.mitsuba()
        out = (mi.load_dict(bsdf), emitter)
        self.materials[index] = out
        return out

    # meshes ---------------------------------------------------------------------------------
    def primitive_triangles(self, prim, where: str):
        doc = self.doc
        mode = 4 if prim.mode is None else prim.mode
        if mode in _MODES:
            self.skip(f"{_MODES[mode]} primitives")
            return None
        if mode not in (4, 5, 6):
            raise InputError(f"{doc.path}: {where} has mode {mode}, not a glTF 2.0 topology")
        attrs = prim.attributes
        if attrs is None or attrs.POSITION is None:
            raise InputError(f"{doc.path}: {where} has no POSITION attribute")
        pos = doc.accessor(attrs.POSITION, f"{where} POSITION", (3,))
        nrm = doc.accessor(attrs.NORMAL, f"{where} NORMAL", (3,)) if attrs.NORMAL is not None else None
        uv = doc.accessor(attrs.TEXCOORD_0, f"{where} TEXCOORD_0", (2,)) \
            if attrs.TEXCOORD_0 is not None else None
        for a, v in ((nrm, "NORMAL"), (uv, "TEXCOORD_0")):
            if a is not None and len(a) != len(pos):
                raise InputError(f"{doc.path}: {where} has {len(a)} {v} values for {len(pos)} "
                                 f"positions")
        if attrs.COLOR_0 is not None:
            self.skip("COLOR_0 vertex colours")
        if prim.targets:
            self.skip("morph targets")
        for ext in (prim.extensions or {}):
            self.skip(ext)
        if prim.indices is not None:
            a = doc.item("accessors", prim.indices, f"{where} indices")
            if a.componentType not in (5121, 5123, 5125) or a.type != "SCALAR":
                raise InputError(f"{doc.path}: accessors[{prim.indices}] ({where} indices) must "
                                 f"be unsigned byte, short or int scalars")
            idx = doc.accessor(prim.indices, f"{where} indices", (1,), floats=False)[:, 0]
            if len(idx) and (idx.max() >= len(pos)):
                raise InputError(f"{doc.path}: accessors[{prim.indices}] ({where} indices) has "
                                 f"index {int(idx.max())} for {len(pos)} vertices")
        else:
            idx = np.arange(len(pos))
        if mode == 4:
            tri = idx[:len(idx) // 3 * 3].reshape(-1, 3)
        elif mode == 5:  # strip: §3.7.2.1, every other triangle flipped to keep the winding
            k = np.arange(max(len(idx) - 2, 0))
            tri = np.stack([idx[k], idx[k + 1 + (k % 2)], idx[k + 2 - (k % 2)]], -1)
        else:  # fan
            k = np.arange(1, max(len(idx) - 1, 1))
            tri = np.stack([np.full(len(k), idx[0] if len(idx) else 0), idx[k], idx[k + 1]], -1) \
                if len(idx) >= 3 else np.zeros((0, 3), np.int64)
        return pos, nrm, uv, tri

    def mesh(self, mesh_index: int, world: np.ndarray, node_index: int):
        doc = self.doc
        mesh = doc.item("meshes", mesh_index, f"nodes[{node_index}]")
        mi = backend.mitsuba()
        import drjit as dr

        lin = world[:3, :3]
        flip = np.linalg.det(lin) < 0
        try:
            nmat = np.linalg.inv(lin).T
        except np.linalg.LinAlgError:
            nmat = None
        made = 0
        for p, prim in enumerate(mesh.primitives or []):
            where = f"meshes[{mesh_index}].primitives[{p}]"
            got = self.primitive_triangles(prim, where)
            if got is None:
                continue
            pos, nrm, uv, tri = got
            p_w = pos @ lin.T + world[:3, 3]
            area = np.linalg.norm(np.cross(p_w[tri[:, 1]] - p_w[tri[:, 0]],
                                           p_w[tri[:, 2]] - p_w[tri[:, 0]]), axis=1)
            tri = tri[area > 0]
            if len(tri) == 0:
                continue
            if flip:
                tri = tri[:, ::-1]
            has_n = nrm is not None and nmat is not None
            if has_n:
                n_w = nrm @ nmat.T
                length = np.linalg.norm(n_w, axis=1, keepdims=True)
                n_w = np.where(length > 0, n_w / np.where(length > 0, length, 1), 0.0)
            bsdf, emitter = self.material(prim.material)
            props = mi.Properties()
            props["bsdf"] = bsdf
            if emitter is not None:
                props["emitter"] = mi.load_dict(emitter)
            name = f"node{node_index}_mesh{mesh_index}_prim{p}"
            m = mi.Mesh(name, len(p_w), len(tri), props=props, has_vertex_normals=has_n,
                        has_vertex_texcoords=uv is not None)
            params = mi.traverse(m)
            params["vertex_positions"] = mi.Float(np.ascontiguousarray(p_w, np.float32).ravel())
            params["faces"] = mi.UInt32(np.ascontiguousarray(tri, np.uint32).ravel())
            if has_n:
                params["vertex_normals"] = mi.Float(np.ascontiguousarray(n_w, np.float32).ravel())
            if uv is not None:
                params["vertex_texcoords"] = mi.Float(np.ascontiguousarray(uv, np.float32).ravel())
            params.update()
            dr.eval()
            self.objects[name] = m
            made += 1
        if not made:
            raise InputError(f"{doc.path}: meshes[{mesh_index}] (nodes[{node_index}]) has no "
                             f"triangles")

    # lights -----------------------------------------------------------------------------------
    def light(self, index, world: np.ndarray, node_index: int):
        doc = self.doc
        lights = ((doc.raw.get("extensions") or {}).get("KHR_lights_punctual") or {}).get("lights")
        if not isinstance(lights, list) or not isinstance(index, int) or not 0 <= index < len(lights):
            raise InputError(f"{doc.path}: nodes[{node_index}] refers to KHR_lights_punctual "
                             f"light {index!r}, but the file has "
                             f"{len(lights) if isinstance(lights, list) else 0}")
        L = lights[index]
        kind = L.get("type")
        color = np.asarray(L.get("color", (1, 1, 1)), np.float64)
        intensity = float(L.get("intensity", 1.0))
        if color.shape != (3,) or not np.all(np.isfinite(color)) or not math.isfinite(intensity) \
                or intensity < 0 or np.any(color < 0):
            raise InputError(f"{doc.path}: KHR_lights_punctual light {index} has a bad color or "
                             f"intensity")
        value = {"type": "rgb", "value": [float(c) for c in color * intensity / LUMENS_PER_WATT]}
        origin = world[:3, 3]
        d = world[:3, :3] @ np.array([0.0, 0.0, -1.0])
        if "range" in L and kind != "directional":
            self.skip("KHR_lights_punctual range")
        name = f"light{index}_node{node_index}"
        if kind == "point":
            self.objects[name] = {"type": "point", "position": [float(v) for v in origin],
                                  "intensity": value}
            return
        if not np.linalg.norm(d) > 0:
            raise InputError(f"{doc.path}: nodes[{node_index}]'s transform gives its "
                             f"{kind} light no direction")
        d = d / np.linalg.norm(d)
        if kind == "directional":
            self.objects[name] = {"type": "directional", "direction": [float(v) for v in d],
                                  "irradiance": value}
        elif kind == "spot":
            spot = L.get("spot") or {}
            inner = float(spot.get("innerConeAngle", 0.0))
            outer = float(spot.get("outerConeAngle", math.pi / 4))
            if not (0 <= inner < outer <= math.pi / 2):
                raise InputError(f"{doc.path}: KHR_lights_punctual light {index} has cone "
                                 f"angles {inner}, {outer}; they must satisfy 0 <= inner < outer "
                                 f"<= pi/2")
            mi = backend.mitsuba()
            up = [0.0, 1.0, 0.0] if abs(d[1]) < 0.9 else [1.0, 0.0, 0.0]
            self.objects[name] = {
                "type": "spot", "intensity": value,
                "cutoff_angle": math.degrees(outer), "beam_width": math.degrees(inner),
                "to_world": mi.ScalarTransform4f().look_at(
                    origin=[float(v) for v in origin], target=[float(v) for v in origin + d],
                    up=up)}
        else:
            raise InputError(f"{doc.path}: KHR_lights_punctual light {index} has type "
                             f"{kind!r}, not point, spot or directional")

    # hierarchy --------------------------------------------------------------------------------
    def walk(self, roots):
        doc = self.doc
        stack = [(r, np.eye(4), ()) for r in reversed(roots)]
        while stack:
            index, parent, seen = stack.pop()
            if index in seen:
                raise InputError(f"{doc.path}: nodes[{index}] is its own ancestor (a cycle in the "
                                 f"node hierarchy)")
            node = doc.item("nodes", index, "the node hierarchy")
            try:
                world = parent @ local_matrix(node)
            except ValueError as e:
                raise InputError(f"{doc.path}: nodes[{index}]: {e}") from None
            if node.mesh is not None and self.geometry:
                self.mesh(node.mesh, world, index)
            if node.skin is not None:
                self.skip("skins")
            if node.camera is not None:
                self.cameras.append((node.camera, world, index))
            for ext, body in (node.extensions or {}).items():
                if ext == "KHR_lights_punctual":
                    if self.geometry:
                        self.light((body or {}).get("light"), world, index)
                else:
                    self.skip(ext)
            for child in reversed(node.children or []):
                stack.append((child, world, seen + (index,)))


def check_document(doc: _Doc) -> None:
    """Refuse what shbake cannot render as the file means: required extensions it does not
    read (§3.12), EXT_lights_image_based (give the map as ``env=`` instead)."""
    required = [e for e in (doc.gltf.extensionsRequired or []) if e not in READ_EXTENSIONS]
    if required:
        raise InputError(f"{doc.path}: requires {', '.join(required)}, which shbake does not "
                         f"read (glTF 2.0 §3.12: a file is not loaded without its required "
                         f"extensions)")
    if "EXT_lights_image_based" in (doc.raw.get("extensions") or {}):
        raise InputError(f"{doc.path}: uses EXT_lights_image_based, which shbake does not read; "
                         f"give the environment as a lat-long map with env=")


def _warn_unsupported(path: str, doc: _Doc, b: _Builder, camera_used: bool) -> None:
    u = b.unsupported
    if doc._list("animations"):
        u["animations"] += len(doc._list("animations"))
    if b.cameras and not camera_used:
        u["cameras"] += len(b.cameras)
    scenes = doc._list("scenes")
    if len(scenes) > 1:
        u["scenes other than the default"] += len(scenes) - 1
    for ext in (doc.raw.get("extensions") or {}):
        if ext != "KHR_lights_punctual":
            u[ext] += 1
    if u:
        parts = [f"{k} ({v})" for k, v in sorted(u.items())]
        warnings.warn(f"{path}: not supported, ignored: {', '.join(parts)}",
                      GltfUnsupportedWarning, stacklevel=4)


@dataclasses.dataclass(frozen=True)
class Camera:
    """A camera of the scene as :func:`cameras` meets it: ``cameras[index]`` of the file on
    ``nodes[node]``, its ``type`` (``perspective`` or ``orthographic``), ``yfov`` (radians) and
    ``aspect_ratio`` (width / height, or None) of a perspective camera, ``znear``, and the
    node's world transform (4 × 4, glTF's camera frame: looking along −Z, +Y up)."""

    index: int
    node: int
    type: str
    yfov: float | None
    aspect_ratio: float | None
    znear: float | None
    world: np.ndarray


def _camera(doc: _Doc, cam_index: int, world: np.ndarray, node: int) -> Camera:
    cam = doc.item("cameras", cam_index, f"nodes[{node}]")
    if cam.type == "perspective" and cam.perspective is not None:
        p = cam.perspective
        yfov = float(p.yfov)
        if not 0 < yfov < math.pi:
            raise InputError(f"{doc.path}: cameras[{cam_index}] has yfov {yfov}, not in (0, pi)")
        ratio = None if p.aspectRatio is None else float(p.aspectRatio)
        if ratio is not None and not (math.isfinite(ratio) and ratio > 0):
            raise InputError(f"{doc.path}: cameras[{cam_index}] has aspectRatio {ratio}, not a "
                             f"positive number")
        return Camera(cam_index, node, "perspective", yfov, ratio, p.znear, world)
    kind = str(cam.type) if cam.type != "perspective" else "perspective without its parameters"
    return Camera(cam_index, node, kind, None, None, None, world)


def _cameras(doc: _Doc, b: _Builder) -> list:
    return [_camera(doc, c, world, node) for c, world, node in b.cameras]


def cameras(path) -> list:
    """The cameras of a glTF file's default scene as :class:`Camera` records, in the node
    traversal order (module docstring): what ``fit`` pairs with its images, in order.  Reads
    the hierarchy only (no mesh is built).

    Raises
    ------
    InputError
        What :func:`load_gltf` refuses in the document, or a bad camera.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputError(f"{path}: {'a folder, not' if os.path.isdir(path) else 'no such'} "
                         f"scene file")
    doc = _Doc(path)
    check_document(doc)
    b = _Builder(doc)
    b.geometry = False
    b.walk(_roots(doc))
    return _cameras(doc, b)


def camera_sensor(camera: Camera, width: int, height: int, spp: int) -> dict:
    """A perspective :class:`Camera` as Mitsuba's ``perspective`` sensor dict with a
    ``width`` × ``height`` RGBA film (box filter) and ``spp`` samples."""
    mi = backend.mitsuba()
    m = camera.world @ np.diag([-1.0, 1.0, -1.0, 1.0])
    return {"type": "perspective", "fov": math.degrees(camera.yfov), "fov_axis": "y",
            "near_clip": float(camera.znear or 0.01),
            "to_world": mi.ScalarTransform4f(m.tolist()),
            "sampler": {"type": "independent", "sample_count": int(spp)},
            "film": {"type": "hdrfilm", "width": int(width), "height": int(height),
                     "pixel_format": "rgba", "rfilter": {"type": "box"}}}


def _sensor(doc: _Doc, b: _Builder, spp: int, size: int) -> dict:
    for camera in _cameras(doc, b):
        if camera.type == "perspective":
            return camera_sensor(camera, size, size, spp)
    raise InputError(f"{doc.path}: the scene has no perspective camera; compare renders the "
                     f"glTF scene through its first perspective camera")


def _sensors(doc: _Doc, b: _Builder, films, spp: int) -> dict:
    """Every camera as a sensor (keys in traversal order), film k of size ``films[k]``."""
    cams = _cameras(doc, b)
    other = [c for c in cams if c.type != "perspective"]
    if other:
        raise InputError(f"{doc.path}: cameras[{other[0].index}] (nodes[{other[0].node}]) is "
                         f"{other[0].type}; only perspective cameras are rendered")
    if len(cams) != len(films):
        raise InputError(f"{doc.path}: the scene has {len(cams)} camera(s) and {len(films)} "
                         f"film size(s) were given")
    return {f"sensor_{k:04d}": camera_sensor(c, w, h, spp)
            for k, (c, (w, h)) in enumerate(zip(cams, films))}


def _roots(doc: _Doc) -> list:
    """The root nodes of the default scene (§3.5.1)."""
    scenes = doc._list("scenes")
    if scenes:
        which = doc.gltf.scene if doc.gltf.scene is not None else 0
        return doc.item("scenes", which, "the file's scene").nodes or []
    # §3.5.1: no scene: the file holds no scene to render, only parts; take every root
    children = {c for n in doc._list("nodes") for c in (n.children or [])}
    return [i for i in range(len(doc._list("nodes"))) if i not in children]


def check_max_depth(max_depth, where: str) -> int:
    """The path integrator's ``max_depth``: an integer >= 1 (Mitsuba's -1, unbounded, is not
    offered: a probe must finish)."""
    if isinstance(max_depth, bool) or not isinstance(max_depth, (int, np.integer)) or \
            not 1 <= int(max_depth) <= 1024:
        raise UsageError(f"{where}: max_depth={max_depth!r} must be an integer in [1, 1024]")
    return int(max_depth)


def load_gltf(path, env_image=None, max_depth: int = DEFAULT_MAX_DEPTH, spp: int | None = None,
              size: int | None = None, films=None):
    """A glTF 2.0 file as a loaded ``mi.Scene`` (module docstring for what becomes what).

    Parameters
    ----------
    path : str or os.PathLike
        A ``.gltf`` or ``.glb`` file (told by content).
    env_image : numpy.ndarray, optional
        An (H, W, 3) lat-long environment, Mitsuba's mapping; none: no environment.
    max_depth : int
        The path integrator's longest path.
    spp, size : int, optional
        With both, the scene gets the file's first perspective camera as a sensor of
        ``size``×``size`` pixels and ``spp`` samples (what ``compare`` renders).
    films : sequence of (width, height), optional
        With ``spp``: every camera of the file (:func:`cameras`, in that order; all must be
        perspective) as a sensor, sensor k's film ``films[k]`` (what ``fit`` renders).

    Returns
    -------
    mitsuba.Scene
        With a ``path`` integrator; a :class:`GltfUnsupportedWarning` names what is ignored.

    Raises
    ------
    InputError
        A file that is not glTF 2.0 or is broken (truncated, a missing buffer or image file, a
        bad accessor or index, a mesh without triangles), a required extension shbake does not
        read, EXT_lights_image_based, (with ``spp`` and ``size``) no perspective camera, or
        (with ``films``) a camera that is not perspective or a number of films that is not
        the number of cameras.
    UsageError
        A bad max_depth, or a texture over the pixel limit.
    """
    path = os.fspath(path)
    max_depth = check_max_depth(max_depth, "load_gltf()")
    if os.path.isdir(path):
        raise InputError(f"{path}: a folder, not a scene file")
    if not os.path.isfile(path):
        raise InputError(f"{path}: no such scene file")
    doc = _Doc(path)
    check_document(doc)
    b = _Builder(doc)
    b.walk(_roots(doc))
    mi = backend.mitsuba()
    d = {"type": "scene", "integrator": {"type": "path", "max_depth": max_depth}}
    d.update(b.objects)
    if env_image is not None:
        d["environment"] = {"type": "envmap",
                            "bitmap": mi.Bitmap(np.ascontiguousarray(env_image, np.float32))}
    camera_used = spp is not None and (size is not None or films is not None)
    if films is not None:
        d.update(_sensors(doc, b, films, spp))
    elif camera_used:
        d["sensor"] = _sensor(doc, b, spp, size)
    _warn_unsupported(path, doc, b, camera_used)
    try:
        return mi.load_dict(d)
    except Exception as e:  # Mitsuba refuses what got past the checks: one line
        raise InputError(f"{path}: Mitsuba could not build the glTF scene "
                         f"({' '.join(str(e).split())[:500]})") from None

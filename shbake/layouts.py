"""Environment layouts: lat-long, cube crosses, six faces, angular maps; reading and converting.

==========  ========================  ==========================================================
layout      image                     mapping (:mod:`shbake.conventions`)
==========  ========================  ==========================================================
latlong     W×H, 2:1                  Mitsuba's envmap; bilinear texels, projected exactly
hcross      4N×3N                     cube faces in a horizontal cross; box texels
vcross      3N×4N                     cube faces in a vertical cross (-Z rotated 180°)
faces       six N×N files             px nx py ny pz nz, in that order on the command line
angular     N×N                       Debevec's light probe; outside the circle ignored
==========  ========================  ==========================================================

``auto`` (the default) picks lat-long for 2:1 and a cross for 4:3 / 3:4, and records that it
chose (``source["layout"]``, ``source["layout_chosen"] = "auto"``).  A square image is
ambiguous (an angular map, or one face) and is refused with the list of layouts.

Files made in other conventions: ``mirror="x"|"y"|"z"`` reflects every direction of the file
(applied exactly to the coefficients, any layout); ``flip=True`` reads every cube face bottom
row first.

Converting (:func:`convert`) samples the source's radiance function with bilinear filtering
(lat-long: Mitsuba's interpolant; cube: within each face, clamped at its edges; angular: pixels
outside the circle have no weight).  When the target has fewer pixels than the source, every
target texel averages k×k samples, k = ⌈2√(source pixels / target pixels)⌉ (at most 16: the
factor 2 covers the lat-long's denser texels near its poles); otherwise k = 1.
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from . import conventions as cv
from .envmap import LatLong, check_latlong_size, read_exr, validate_image
from .errors import InputError

LAYOUTS = ("latlong", "hcross", "vcross", "faces", "angular")
CUBE_LAYOUTS = ("hcross", "vcross", "faces")


@dataclasses.dataclass(frozen=True)
class CubeMap:
    """A cube map: ``image`` (6, N, N, 3) float32 faces +X, -X, +Y, -Y, +Z, -Z (row 0 = t 0)."""

    image: np.ndarray
    source: dict

    @property
    def size(self) -> int:
        return self.image.shape[1]


@dataclasses.dataclass(frozen=True)
class AngularMap:
    """An angular map: ``image`` (N, N, 3) float32; pixels whose centre is outside the circle
    are 0 (they are ignored)."""

    image: np.ndarray
    source: dict

    @property
    def size(self) -> int:
        return self.image.shape[0]


# ----------------------------------------------------------------------------------------------
# Sizes and detection
# ----------------------------------------------------------------------------------------------
def detect(w: int, h: int, where: str) -> str:
    """The layout ``auto`` picks for a w×h image, or InputError listing the layouts."""
    if w == 2 * h:
        return "latlong"
    if 3 * w == 4 * h:
        return "hcross"
    if 4 * w == 3 * h:
        return "vcross"
    why = "square: an angular map or a single face" if w == h else "no layout has this shape"
    raise InputError(f"{where}: cannot tell the layout of a {w}x{h} image ({why}); choose one "
                     f"with --layout {'|'.join(LAYOUTS)}")


def check_size(layout: str, w: int, h: int, where: str) -> None:
    """InputError unless a w×h image can hold ``layout``."""
    if layout == "latlong":
        check_latlong_size(w, h, where)
    elif layout in cv.CROSSES:
        (cw, ch), _ = cv.CROSSES[layout]
        if w % cw or h % ch or w // cw != h // ch or w < cw:
            raise InputError(f"{where}: a {layout} is {cw}N x {ch}N pixels (N the face size), "
                             f"got {w}x{h}")
    elif layout in ("faces", "angular"):
        if w != h or w < 2:
            raise InputError(f"{where}: {'a cube face' if layout == 'faces' else 'an angular map'}"
                             f" is square (at least 2x2), got {w}x{h}")
    else:
        raise ValueError(f"layout must be one of auto, {', '.join(LAYOUTS)}, got {layout!r}")


def faces_from_cross(image: np.ndarray, layout: str) -> np.ndarray:
    """(6, N, N, 3) faces of a cross image (see the conventions table)."""
    (cw, _), cells = cv.CROSSES[layout]
    n = image.shape[1] // cw
    faces = []
    for col, row, rotated in cells:
        f = image[row * n:(row + 1) * n, col * n:(col + 1) * n]
        faces.append(f[::-1, ::-1] if rotated else f)
    return np.ascontiguousarray(np.stack(faces))


def cross_from_faces(faces: np.ndarray, layout: str) -> np.ndarray:
    """The cross image of (6, N, N, C) faces; cells without a face are 0."""
    (cw, ch), cells = cv.CROSSES[layout]
    n = faces.shape[1]
    out = np.zeros((ch * n, cw * n) + faces.shape[3:], dtype=faces.dtype)
    for f, (col, row, rotated) in zip(faces, cells):
        out[row * n:(row + 1) * n, col * n:(col + 1) * n] = f[::-1, ::-1] if rotated else f
    return out


def outside_mask(n: int) -> np.ndarray:
    """(n, n) True where an angular map's pixel centre is outside the circle."""
    u, v = cv.angular_pixel_uv(n)
    return np.hypot(u[None, :], v[:, None]) > 1.0


# ----------------------------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------------------------
def read(paths, layout: str = "auto", layer: str | None = None, max_pixels: int | None = None,
         flip: bool = False, keep_header: bool = False):
    """A LatLong, CubeMap or AngularMap from one EXR path (six for ``layout="faces"``)."""
    paths = [os.fspath(p) for p in ([paths] if isinstance(paths, (str, os.PathLike)) else paths)]
    if not paths:
        raise InputError("no input file")
    if layout not in ("auto",) + LAYOUTS:
        raise ValueError(f"layout must be one of auto, {', '.join(LAYOUTS)}, got {layout!r}")
    if layout == "faces":
        if len(paths) != 6:
            raise InputError(f"--layout faces takes 6 files (+X -X +Y -Y +Z -Z), got {len(paths)}")
        first = {}

        def face_check(w, h, p):  # from each header, before its pixels are decoded
            check_size("faces", w, h, p)
            fw, fh = first.setdefault("size", (w, h))
            if (w, h) != (fw, fh):
                raise InputError(f"{p}: {w}x{h}, but {paths[0]} is {fw}x{fh}: the six faces must "
                                 f"be one size")

        maps = [read_exr(p, layer=layer, max_pixels_=max_pixels, keep_header=keep_header,
                         size_check=lambda w, h, p=p: face_check(w, h, p)) for p in paths]
        src = dict(maps[0].source, path=paths[0], faces=paths, layout="faces")
        faces = np.stack([m.image for m in maps])
        return flipped(CubeMap(image=faces, source=src), flip)
    if len(paths) != 1:
        raise InputError(f"{paths[0]}: {len(paths)} files for one {layout} map")
    path, chosen = paths[0], {}

    def size_check(w, h):
        chosen["layout"] = detect(w, h, path) if layout == "auto" else layout
        check_size(chosen["layout"], w, h, path)

    env = read_exr(path, layer=layer, max_pixels_=max_pixels, size_check=size_check,
                   keep_header=keep_header)
    src = dict(env.source, layout=chosen["layout"])
    if layout == "auto":
        src["layout_chosen"] = "auto"
    return flipped(from_image(env.image, chosen["layout"], src), flip)


def from_image(image: np.ndarray, layout: str, source: dict | None = None):
    """Wrap a decoded image (or (6, N, N, 3) faces) as the environment type of ``layout``."""
    src = dict(source or {"array": "array"}, layout=layout)
    if layout == "faces":
        img = np.asarray(image)
        if img.ndim != 4 or img.shape[0] != 6 or img.shape[1] != img.shape[2] or img.shape[3] != 3:
            raise InputError(f"{src.get('path', 'array')}: faces must be (6, N, N, 3), got {img.shape}")
        return CubeMap(image=np.ascontiguousarray(img, dtype=np.float32), source=src)
    img = validate_image(image, src.get("path", "array"), latlong=False)
    check_size(layout, img.shape[1], img.shape[0], src.get("path", "array"))
    if layout == "latlong":
        return LatLong(image=img, source=src)
    if layout in cv.CROSSES:
        n = img.shape[1] // cv.CROSSES[layout][0][0]
        return CubeMap(image=faces_from_cross(img, layout), source=dict(src, face_size=n))
    out = outside_mask(img.shape[0])
    src["ignored_outside_circle"] = int(out.sum())
    return AngularMap(image=np.where(out[..., None], np.float32(0), img), source=src)


def flipped(env, flip: bool):
    """``env`` with its cube faces read bottom row first when ``flip`` (cube layouts only)."""
    if not flip:
        return env
    if not isinstance(env, CubeMap):
        raise ValueError(f"--flip applies to cube layouts ({', '.join(CUBE_LAYOUTS)}); for a "
                         f"{env.source.get('layout')} map a vertical flip is --mirror y")
    return CubeMap(image=np.ascontiguousarray(env.image[:, ::-1]), source=dict(env.source, flip=True))


# ----------------------------------------------------------------------------------------------
# Projection and mirroring
# ----------------------------------------------------------------------------------------------
def project(env, l_max: int) -> np.ndarray:
    """Exact world-frame radiance coefficients (N, 3) of any environment type."""
    from .project import project_latlong
    from .texels import project_angular, project_cube

    if isinstance(env, CubeMap):
        return project_cube(env.image, l_max)
    if isinstance(env, AngularMap):
        return project_angular(env.image, l_max)
    return project_latlong(env.image, l_max)


def mirror(coeffs: np.ndarray, axis: str) -> np.ndarray:
    """Coefficients of the lighting reflected in ``axis`` (x → -x etc.): L'(d) = L(M d)."""
    from .project import mirror_signs

    return coeffs * mirror_signs(axis, math.isqrt(coeffs.shape[0]) - 1)[:, None]


# ----------------------------------------------------------------------------------------------
# Radiance functions and conversion
# ----------------------------------------------------------------------------------------------
def _bilinear(img: np.ndarray, col, row, weight=None) -> np.ndarray:
    """Bilinear lookup at continuous pixel coordinates, clamped to the image; with ``weight``
    (H, W), texels are weighted by it and the weights renormalized (0 where all are 0)."""
    h, w = img.shape[:2]
    col = np.clip(col, 0.0, w - 1)
    row = np.clip(row, 0.0, h - 1)
    c0 = np.minimum(np.floor(col).astype(np.int64), max(w - 2, 0))
    r0 = np.minimum(np.floor(row).astype(np.int64), max(h - 2, 0))
    fc, fr = col - c0, row - r0
    c1, r1 = np.minimum(c0 + 1, w - 1), np.minimum(r0 + 1, h - 1)
    acc = np.zeros(np.shape(col) + (img.shape[2],))
    wsum = np.zeros(np.shape(col))
    for rr, wr in ((r0, 1 - fr), (r1, fr)):
        for cc, wc in ((c0, 1 - fc), (c1, fc)):
            k = wr * wc * (1.0 if weight is None else weight[rr, cc])
            acc += k[..., None] * img[rr, cc]
            wsum += k
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(wsum[..., None] > 0, acc / wsum[..., None], 0.0)


def radiance(env, dirs: np.ndarray) -> np.ndarray:
    """The source's radiance function (bilinear) at unit directions (..., 3), float64."""
    d = np.asarray(dirs, dtype=np.float64)
    if isinstance(env, CubeMap):
        n = env.size
        face, sc, tc = cv.dir_to_cube(d[..., 0], d[..., 1], d[..., 2])
        out = np.empty(d.shape[:-1] + (3,))
        for f in range(6):
            sel = face == f
            out[sel] = _bilinear(env.image[f], (sc[sel] + 1) * n / 2 - 0.5, (tc[sel] + 1) * n / 2 - 0.5)
        return out
    if isinstance(env, AngularMap):
        n = env.size
        u, v = cv.dir_to_angular(d[..., 0], d[..., 1], d[..., 2])
        return _bilinear(env.image, (u + 1) * n / 2 - 0.5, (1 - v) * n / 2 - 0.5,
                         weight=(~outside_mask(n)).astype(np.float64))
    return cv.latlong_lookup(env.image, d[..., 0], d[..., 1], d[..., 2])


def _target_dirs(layout: str, size: int, k: int, rows: slice):
    """Directions (rows, cols, k·k, 3) of k×k sub-samples of target texels, and a validity
    mask (same shape without the 3), for one block of rows (a face's rows for cube layouts:
    ``rows`` is then over 6·N stacked face rows)."""
    off = (np.arange(k) + 0.5) / k
    if layout == "latlong":
        h, w = size, 2 * size
        j = np.arange(h)[rows].astype(float)
        dv = 1.0 / (h - 1)
        v0 = np.maximum(j * dv - dv / 2, 0.0)
        v1 = np.minimum(j * dv + dv / 2, 1.0)
        v = v0[:, None] + (v1 - v0)[:, None] * off[None, :]  # (rows, k)
        u = (np.arange(w)[:, None] + off[None, :]) / w  # (cols, k)
        uu = np.broadcast_to(u[None, :, None, :], (len(j), w, k, k))
        vv = np.broadcast_to(v[:, None, :, None], (len(j), w, k, k))
        d = np.stack(cv.uv_to_dir(uu, vv), -1).reshape(len(j), w, k * k, 3)
        return d, np.ones(d.shape[:-1], bool)
    n = size
    a = -1.0 + (np.arange(n)[:, None] + off[None, :]) * (2.0 / n)  # (n, k)
    if layout == "angular":
        j = np.arange(n)[rows]
        vv = 1.0 - (j[:, None] + off[None, :]) * (2.0 / n)
        u = np.broadcast_to(a[None, :, None, :], (len(j), n, k, k))
        v = np.broadcast_to(vv[:, None, :, None], (len(j), n, k, k))
        ok = (np.hypot(u, v) <= 1.0) & ~outside_mask(n)[j][:, :, None, None]
        return cv.angular_to_dir(u, v).reshape(len(j), n, k * k, 3), ok.reshape(len(j), n, k * k)
    g = np.arange(6 * n)[rows]  # stacked face rows
    face, j = g // n, g % n
    tc = -1.0 + (j[:, None] + off[None, :]) * (2.0 / n)
    sc = np.broadcast_to(a[None, :, None, :], (len(g), n, k, k))
    tcc = np.broadcast_to(tc[:, None, :, None], (len(g), n, k, k))
    ff = np.broadcast_to(face[:, None, None, None], (len(g), n, k, k))
    d = cv.cube_to_dir(ff, sc, tcc).reshape(len(g), n, k * k, 3)
    return d, np.ones(d.shape[:-1], bool)


def default_size(env, layout: str) -> int:
    """A target size with about as many pixels as the source."""
    px = env.image[..., 0].size
    if layout == "latlong":
        return max(cv.MIN_ROWS, round(math.sqrt(px / 2)))
    if layout == "angular":
        return max(2, round(math.sqrt(px * 4 / math.pi)))
    return max(1, round(math.sqrt(px / 6)))


def resample(env, layout: str, size: int | None = None) -> np.ndarray:
    """The source's radiance resampled into ``layout``: (H, W, 3) float32 for latlong, crosses
    and angular, (6, N, N, 3) for faces.  ``size``: lat-long height, face size or angular
    diameter (default: :func:`default_size`)."""
    if layout not in LAYOUTS:
        raise ValueError(f"convert: layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
    size = default_size(env, layout) if size is None else int(size)
    if size < (cv.MIN_ROWS if layout == "latlong" else 1 if layout != "angular" else 2):
        raise ValueError(f"convert: size {size} is too small for {layout}")
    cube = layout in CUBE_LAYOUTS
    shape = (6 * size, size) if cube else (size, 2 * size) if layout == "latlong" else (size, size)
    ratio = env.image[..., 0].size / (shape[0] * shape[1])
    k = 1 if ratio <= 1 else int(min(16, math.ceil(2 * math.sqrt(ratio))))
    out = np.zeros(shape + (3,))
    per = max(1, (1 << 20) // (shape[1] * k * k))
    for r0 in range(0, shape[0], per):
        rows = slice(r0, min(shape[0], r0 + per))
        d, ok = _target_dirs(layout, size, k, rows)
        val = radiance(env, d) * ok[..., None]
        cnt = ok.sum(axis=-1)[..., None]
        with np.errstate(invalid="ignore", divide="ignore"):
            out[rows] = np.where(cnt > 0, val.sum(axis=-2) / np.maximum(cnt, 1), 0.0)
    out = out.astype(np.float32)
    if cube:
        faces = out.reshape(6, size, size, 3)
        return faces if layout == "faces" else cross_from_faces(faces, layout)
    return out


_STRUCTURAL = {"channels", "compression", "dataWindow", "displayWindow", "lineOrder", "type",
               "tiles", "chunkCount", "version", "name", "envmap", "chromaticities"}


def convert(paths, to: str, output, size: int | None = None, layout: str = "auto",
            layer: str | None = None, flip: bool = False) -> dict:
    """Convert an environment file to layout ``to`` and write it atomically: ``output`` is an
    EXR, or for ``to="faces"`` a folder that receives px.exr ... nz.exr (all six staged, then
    renamed).  Chromaticities, pixel type and the header's other attributes are kept.  Returns
    a summary (layout from, to, size, supersampling)."""
    import contextlib

    from .atomic import atomic_path, make_folder
    from .envmap import chroma_to_rec709, write_exr

    env = read(paths, layout, layer=layer, flip=flip, keep_header=True)
    src = dict(env.source)
    header = src.pop("header", {})
    size = default_size(env, to) if size is None else int(size)
    img = resample(env, to, size)
    attrs = {k: v for k, v in header.items() if k not in _STRUCTURAL}
    chroma = header.get("chromaticities")
    if "converted_to" in src:  # back to the file's own primaries (resampling is linear)
        img = (img @ np.linalg.inv(chroma_to_rec709(chroma)).T.astype(np.float32)).astype(np.float32)
        attrs["chromaticities"] = chroma
    ptype = "float16" if src.get("pixel_type") == "float16" else "float32"
    if to == "faces":
        make_folder(output)
        with contextlib.ExitStack() as stage:
            for name, face in zip(cv.CUBE_FILES, img):
                tmp = stage.enter_context(atomic_path(os.path.join(os.fspath(output), f"{name}.exr"),
                                                      suffix=".exr"))
                write_exr(tmp, face, attributes=attrs, pixel_type=ptype)
    else:
        write_exr(output, img, attributes=attrs, pixel_type=ptype)
    return {"from": src.get("layout"), "to": to, "size": size, "pixel_type": ptype}

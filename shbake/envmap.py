"""Lat-long environment maps: reading and writing EXR files, validation, Mitsuba hand-off.

Reading follows what Mitsuba's ``envmap`` emitter does when it loads the same file, so that a
file baked by shbake and rendered by Mitsuba describe the same lighting:

* RGB or RGBA (alpha ignored), half or float32, any compression OpenEXR supports (ZSTD and
  HTJ2K included, which ``mi.Bitmap`` cannot read), separate R/G/B channels, or luminance-only
  ``Y`` (taken as grey).
* A ``chromaticities`` attribute other than Rec.709/sRGB is converted to linear Rec.709 as
  Mitsuba does: RGB_file → XYZ → RGB_709 with OpenEXR's RGBtoXYZ matrices and **no** chromatic
  adaptation (checked against ``mi.Bitmap`` in ``tests/test_envmap.py``); a half file's
  converted values are rounded to half again, as Mitsuba stores them.
* The file is decoded once; the same float32 array feeds the projection and, where a render
  needs it, Mitsuba (:func:`to_bitmap`).

Pitfall: the OpenEXR binding writes non-contiguous arrays (``img[..., :3]``) as garbage, so every
array is made C-contiguous before it is written.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
import tempfile

import numpy as np

from .atomic import atomic_path
from .backend import LOCK
from .conventions import MIN_ROWS
from .errors import InputError

REC709 = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)

#: Largest map read by default (16384×8192); raise with SHBAKE_MAX_PIXELS or ``max_pixels``.
DEFAULT_MAX_PIXELS = 1 << 27


def max_pixels() -> int:
    """The pixel limit in force: $SHBAKE_MAX_PIXELS if set, else :data:`DEFAULT_MAX_PIXELS`."""
    env = os.environ.get("SHBAKE_MAX_PIXELS")
    try:
        return int(env) if env else DEFAULT_MAX_PIXELS
    except ValueError:
        raise InputError(f"SHBAKE_MAX_PIXELS must be an integer, got {env!r}") from None


@dataclasses.dataclass(frozen=True)
class LatLong:
    """A decoded lat-long map: ``image`` (H, W, 3) float32, C-contiguous, linear Rec.709."""

    image: np.ndarray
    source: dict

    @property
    def width(self) -> int:
        return self.image.shape[1]

    @property
    def height(self) -> int:
        return self.image.shape[0]


def rgb_to_xyz(chroma) -> np.ndarray:
    """OpenEXR's RGBtoXYZ(chromaticities, Y=1): primaries scaled so that white has Y = 1."""
    xr, yr, xg, yg, xb, yb, xw, yw = (float(c) for c in chroma)
    prim = np.array([[xr / yr, xg / yg, xb / yb], [1.0, 1.0, 1.0],
                     [(1 - xr - yr) / yr, (1 - xg - yg) / yg, (1 - xb - yb) / yb]])
    white = np.array([xw / yw, 1.0, (1 - xw - yw) / yw])
    return prim * np.linalg.solve(prim, white)


def chroma_to_rec709(chroma) -> np.ndarray:
    """3×3 matrix taking linear RGB in ``chroma`` primaries to linear Rec.709 (no adaptation)."""
    return np.linalg.solve(rgb_to_xyz(REC709), rgb_to_xyz(chroma))


def _is_rec709(chroma) -> bool:
    return bool(np.allclose(np.asarray(chroma, np.float64), REC709, atol=1e-4))


def validate_image(image, where: str, latlong: bool = True) -> np.ndarray:
    """(H, W, 3) float32 C-contiguous (copy-free where possible) lat-long array, or InputError.

    With ``latlong=False`` any image of at least one pixel passes (renders, masks)."""
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] not in (3, 4):
        raise InputError(f"{where}: expected an (H, W, 3) array, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise InputError(f"{where}: expected a float array, got dtype {arr.dtype}")
    h, w = arr.shape[:2]
    if not latlong:
        if h < 1 or w < 1:
            raise InputError(f"{where}: empty image ({w}x{h})")
    else:
        check_latlong_size(w, h, where)
    return np.ascontiguousarray(arr[..., :3], dtype=np.float32)


def check_latlong_size(w: int, h: int, where: str) -> None:
    """A lat-long map is 2:1 with at least MIN_ROWS rows (see conventions)."""
    if h < MIN_ROWS or w < 1:
        raise InputError(f"{where}: a lat-long map needs at least {MIN_ROWS} rows (Mitsuba maps "
                         f"smaller images differently), got {w}x{h}")
    if w != 2 * h:
        raise InputError(f"{where}: a lat-long map is 2:1 (width = 2 x height), got {w}x{h}; "
                         f"shbake does not resample")


def _layers(names) -> list:
    """Layer names of channel names ("diffuse.R" → "diffuse"), in order of appearance."""
    out = []
    for n in names:
        if "." in n and n.rsplit(".", 1)[0] not in out:
            out.append(n.rsplit(".", 1)[0])
    return out


def _channels_to_rgb(path: str, channels: dict, layer: str | None) -> tuple[np.ndarray, str]:
    """RGB pixels of the plain channels (or of ``layer``), and which channels were used."""
    prefix = f"{layer}." if layer else ""
    for group in ("RGB", "RGBA"):
        key = f"{layer}" if layer else group
        ch = channels.get(key)
        if ch is not None and ch.pixels.ndim == 3 and ch.pixels.shape[2] in (3, 4):
            return ch.pixels[..., :3], f"{prefix}{group}"
    if all(f"{prefix}{c}" in channels for c in "RGB"):
        return np.stack([channels[f"{prefix}{c}"].pixels for c in "RGB"], axis=-1), f"{prefix}R,G,B"
    if f"{prefix}Y" in channels:
        y = channels[f"{prefix}Y"].pixels
        return np.repeat(y[..., None], 3, axis=-1), f"{prefix}Y"
    raise InputError(f"{path}: no {prefix}R,{prefix}G,{prefix}B or {prefix}Y channels "
                     f"(has {', '.join(sorted(channels))})")


def _check_header(path: str, header: dict, any_aspect: bool, layer: str | None, limit: int,
                  size_check=None):
    """Refuse what the header alone shows to be unusable, before any pixel is allocated."""
    lo, hi = (np.asarray(v, dtype=np.int64) for v in header["dataWindow"])
    w, h = (int(v) for v in (hi - lo + 1))
    if w < 1 or h < 1:
        raise InputError(f"{path}: empty data window ({w}x{h})")
    if w * h > limit:
        raise InputError(f"{path}: {w}x{h} = {w * h} pixels is over the limit of {limit} (raise it "
                         f"with --max-pixels or SHBAKE_MAX_PIXELS)")
    if size_check is not None:
        size_check(w, h)
    elif not any_aspect:
        check_latlong_size(w, h, path)
    names = [c.name for c in header.get("channels", [])]
    plain = {"R", "G", "B"} <= set(names) or "Y" in names
    layers = _layers(names)
    if layer is None and not plain:
        what = f"layers: {', '.join(layers)} (pick one with --layer NAME)" if layers else \
            f"has {', '.join(sorted(names))}"
        raise InputError(f"{path}: no plain R,G,B or Y channels; {what}")
    if layer is not None and layer not in layers:
        raise InputError(f"{path}: no layer {layer!r} (layers: {', '.join(layers) or 'none'})")


@contextlib.contextmanager
def _captured_fds():
    """Capture what C code prints on fds 1 and 2 (the binding reports corrupt files there).

    Yields a list that receives the captured text once the block ends.  Process-global, so it
    runs under the backend lock.
    """
    out = []
    with LOCK, tempfile.TemporaryFile(mode="w+b") as tmp:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = [os.dup(1), os.dup(2)]
        try:
            os.dup2(tmp.fileno(), 1)
            os.dup2(tmp.fileno(), 2)
            yield out
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            tmp.seek(0)
            out.append(tmp.read().decode("utf-8", "replace"))


def _reason(printed: str, exc: Exception) -> str:
    """The most telling line: OpenEXR's own error code if it printed one, else the exception."""
    for line in printed.splitlines():
        if "EXR_ERR_" in line:
            return " ".join(line.split(": ", 1)[-1].split())
    return " ".join(str(exc).split()) or type(exc).__name__


def read_exr(path, any_aspect: bool = False, layer: str | None = None,
             max_pixels_: int | None = None, size_check=None, keep_header: bool = False) -> LatLong:
    """Decode a lat-long EXR (see the module docstring).  Bad input raises :class:`InputError`.

    ``any_aspect=True`` reads any RGB image (a render, a mask) without the lat-long checks;
    ``layer`` picks a layer ("diffuse" for diffuse.R/G/B); files over ``max_pixels_``
    (default :func:`max_pixels`) are refused from their header, before pixels are allocated.
    ``size_check(w, h)`` replaces the lat-long size check (other layouts, :mod:`shbake.layouts`);
    ``keep_header`` puts the file's header under ``source["header"]`` (not JSON: drop it)."""
    import OpenEXR

    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError(f"{path}: no such file")
    if os.path.isdir(path):
        raise InputError(f"{path}: is a directory, not an EXR file")
    try:
        with open(path, "rb") as fh:
            magic = fh.read(4)
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})") from None
    if magic != b"\x76\x2f\x31\x01":
        what = "empty file" if not magic else "not an OpenEXR file (bad magic number)"
        raise InputError(f"{path}: {what}")
    limit = max_pixels() if max_pixels_ is None else max_pixels_

    def decode(header_only: bool):
        printed = []
        try:
            with _captured_fds() as printed:
                threads = int(os.environ.get("SHBAKE_THREADS", "-1"))
                exr = OpenEXR.File(path, header_only=header_only, num_threads=threads)
                n_parts = len(exr.parts)
                if n_parts == 1:
                    return dict(exr.header()), (None if header_only else exr.channels())
        except Exception as e:  # the binding raises RuntimeError/ValueError with OpenEXR's text
            raise InputError(f"{path}: cannot decode EXR ({_reason(''.join(printed), e)})") from None
        if n_parts == 0:
            raise InputError(f"{path}: cannot decode EXR (no readable part: truncated or corrupt)")
        raise InputError(f"{path}: multi-part EXR ({n_parts} parts); shbake reads single-part "
                         f"lat-long files")

    header, _ = decode(header_only=True)
    _check_header(path, header, any_aspect, layer, limit, size_check)
    header, channels = decode(header_only=False)
    pixels, used = _channels_to_rgb(path, channels, layer)
    src = {"path": path, "channels": used, "pixel_type": str(pixels.dtype),
           "compression": str(header.get("compression", "")).split(".")[-1]}
    chroma = header.get("chromaticities")
    image = validate_image(pixels, path, latlong=not any_aspect and size_check is None)
    if chroma is not None and not _is_rec709(chroma):
        m = chroma_to_rec709(chroma).astype(np.float32)
        image = np.ascontiguousarray(image @ m.T)
        if pixels.dtype == np.float16:  # Mitsuba keeps a half file in half after converting
            image = image.astype(np.float16).astype(np.float32)
        src["chromaticities"] = [round(float(c), 6) for c in chroma]
        src["converted_to"] = "rec709"
    src["width"], src["height"] = image.shape[1], image.shape[0]
    if keep_header:
        src["header"] = header
    return LatLong(image=image, source=src)


def from_array(image, name: str = "array") -> LatLong:
    """Wrap an (H, W, 3) float array already in shbake's lat-long mapping and Rec.709."""
    img = validate_image(image, name)
    return LatLong(image=img, source={"array": name, "width": img.shape[1],
                                      "height": img.shape[0]})


def write_exr(path, image: np.ndarray, compression: str = "ZIP", attributes: dict | None = None,
              pixel_type: str = "float32"):
    """Write an (H, W, 3) float32 (or ``pixel_type="float16"``) EXR atomically (temporary file
    in the target folder, then rename)."""
    import OpenEXR

    if pixel_type not in ("float32", "float16"):
        raise ValueError(f"write_exr(): pixel_type must be float32 or float16, got {pixel_type!r}")
    img = np.ascontiguousarray(np.asarray(image, dtype=pixel_type))
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"write_exr(): image must have shape (H, W, 3), got {img.shape}")
    comp = getattr(OpenEXR, f"{compression.upper()}_COMPRESSION")
    header = {"compression": comp, "type": OpenEXR.scanlineimage}
    header.update(attributes or {})
    with atomic_path(path, suffix=".exr") as tmp:
        with OpenEXR.File(header, {"RGB": img}) as f:
            f.write(tmp)


def to_bitmap(image: np.ndarray):
    """A ``mi.Bitmap`` of the same float32 array (for an ``envmap`` emitter's ``bitmap``)."""
    from .backend import mitsuba

    mi = mitsuba()
    return mi.Bitmap(np.ascontiguousarray(image, dtype=np.float32))

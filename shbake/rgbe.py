"""Radiance ``.hdr`` (RGBE) files, read as Mitsuba 3.9.1's ``mi.Bitmap`` reads them.

Format [1, 2]: a text header (``#?RADIANCE`` or ``#?RGBE``, ``VAR=value`` lines, a blank line),
a resolution line, then scanlines of 4 bytes per pixel (R, G, B mantissas and a shared
exponent E), each either flat or in the "new" run-length encoding (``02 02`` + the width, then
the four components one after the other, in runs: a count byte > 128 repeats the next byte
count - 128 times, a count <= 128 is followed by that many literal bytes).

What Mitsuba does, measured (``tests/test_rgbe.py`` pins each point against ``mi.Bitmap``):

* value = mantissa · 2^(E - 136), and 0 when E = 0 (no +½ offset), in float32;
* only the standard orientation ``-Y H +X W`` (row 0 at the top) is read; Mitsuba fails on the
  others, so shbake refuses them by name;
* ``EXPOSURE=`` and ``PRIMARIES=`` are ignored (shbake records them in ``source`` and warns, so
  that baking matches a render of the same file);
* ``FORMAT=32-bit_rle_xyze`` is read by Mitsuba as if it were RGB; shbake refuses it rather
  than bake XYZ values as RGB.

The decoder is numpy: each literal or run packet is one slice assignment.  Writing is flat
(uncompressed) RGBE, which every reader accepts [2].

References
----------
[1] G. Ward. Real Pixels. Graphics Gems II, 1991 (the RGBE encoding).
[2] G. Ward Larson. The Radiance picture file format; B. Walter, rgbe.c (the run-length
    encoding of scanlines, and ``float2rgbe``: frexp of the largest component).
"""

from __future__ import annotations

import math
import os
import re
import warnings

import numpy as np

from .atomic import atomic_path
from .errors import InputError, UsageError
from .images import Header, Image
from .provenance import Source

#: Largest header, in bytes, read before the resolution line.
MAX_HEADER = 1 << 16
_RESOLUTION = re.compile(rb"^([-+])([XY]) (\d+) ([-+])([XY]) (\d+)$")


class HeaderWarning(UserWarning):
    """A header variable Mitsuba ignores (EXPOSURE, PRIMARIES) was ignored as it does."""


def _parse_header(path: str, raw: bytes):
    """(variables, width, height, offset of the pixel data) from the start of the file."""
    end = raw.find(b"\n\n")
    if end < 0:
        raise InputError(f"{path}: RGBE header has no blank line in its first {len(raw)} bytes "
                         f"(truncated or not an RGBE file)")
    variables = {}
    for line in raw[:end].split(b"\n")[1:]:
        if b"=" in line and not line.startswith(b"#"):
            k, v = line.split(b"=", 1)
            variables[k.strip().decode("ascii", "replace")] = v.strip().decode("ascii", "replace")
    nl = raw.find(b"\n", end + 2)
    if nl < 0:
        raise InputError(f"{path}: RGBE file ends before its resolution line")
    res = raw[end + 2:nl].strip()
    m = _RESOLUTION.match(res)
    if not m:
        raise InputError(f"{path}: bad RGBE resolution line {res[:40]!r} (expected '-Y H +X W')")
    if (m.group(1), m.group(2), m.group(4), m.group(5)) != (b"-", b"Y", b"+", b"X"):
        raise InputError(f"{path}: RGBE orientation {res.decode()!r} is not supported (Mitsuba "
                         f"reads only '-Y H +X W', top row first)")
    return variables, int(m.group(6)), int(m.group(3)), nl + 1


def read(path, layer: str | None = None, check=None):
    """Decode an RGBE file header first (the :mod:`shbake.images` format protocol)."""
    path = os.fspath(path)
    if layer is not None:
        raise InputError(f"{path}: RGBE files have no layers (layer={layer})")
    try:
        with open(path, "rb") as fh:
            head = fh.read(MAX_HEADER)
            variables, w, h, offset = _parse_header(path, head)
            header = Header(path=path, format="hdr", width=w, height=h, attributes=variables)
            fmt = variables.get("FORMAT", "32-bit_rle_rgbe")
            if fmt != "32-bit_rle_rgbe":
                raise InputError(f"{path}: FORMAT={fmt} is not supported (shbake reads "
                                 f"32-bit_rle_rgbe; Mitsuba would read XYZ values as RGB)")
            if check is not None:
                check(header)
            fh.seek(offset)
            data = np.frombuffer(fh.read(), dtype=np.uint8)
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})") from None
    rgbe, encoding = _decode(path, data, w, h)
    e = rgbe[..., 3].astype(np.int32)
    scale = np.where(e > 0, np.ldexp(np.float32(1.0), e - 136), np.float32(0.0)).astype(np.float32)
    pixels = np.ascontiguousarray(rgbe[..., :3].astype(np.float32) * scale[..., None])
    src = Source(path=path, format="hdr", channels="RGBE", pixel_type="rgbe",
                 compression=encoding, width=w, height=h)
    for var in ("EXPOSURE", "PRIMARIES"):
        if var in variables:
            src = src.with_(**{var.lower(): variables[var]})
            warnings.warn(f"{path}: {var}={variables[var]} ignored, as Mitsuba ignores it",
                          HeaderWarning, stacklevel=3)
    return Image(pixels=pixels, source=src, header=header)


def _decode(path: str, data: np.ndarray, w: int, h: int):
    """(H, W, 4) uint8 RGBE bytes of the scanlines, and "rle" or "flat"."""
    out = np.empty((h, w, 4), dtype=np.uint8)
    buf = data.tobytes()  # bytes: fast single-byte indexing; slices come from ``data``
    n, p, rle = len(buf), 0, False
    truncated = InputError(f"{path}: RGBE pixel data is truncated or corrupt")
    for y in range(h):
        if 8 <= w <= 0x7FFF and p + 4 <= n and buf[p] == 2 and buf[p + 1] == 2 \
                and not buf[p + 2] & 0x80:
            if (buf[p + 2] << 8 | buf[p + 3]) != w:
                raise InputError(f"{path}: RGBE scanline {y} has width "
                                 f"{buf[p + 2] << 8 | buf[p + 3]}, the image {w}")
            rle, p = True, p + 4
            for c in range(4):
                row, x = out[y, :, c], 0
                while x < w:
                    if p >= n:
                        raise truncated
                    count = buf[p]
                    if count > 128:
                        count -= 128
                        if x + count > w or p + 1 >= n:
                            raise truncated
                        row[x:x + count] = buf[p + 1]
                        p += 2
                    else:
                        if count == 0 or x + count > w or p + 1 + count > n:
                            raise truncated
                        row[x:x + count] = data[p + 1:p + 1 + count]
                        p += 1 + count
                    x += count
        else:
            if p + 4 * w > n:
                raise truncated
            out[y] = data[p:p + 4 * w].reshape(w, 4)
            p += 4 * w
    return out, ("rle" if rle else "flat")


def write(path, pixels, attributes: dict | None = None, pixel_type: str = "float32") -> None:
    """Write (H, W, 3) pixels as a flat RGBE file, atomically (``float2rgbe`` of [2])."""
    img = np.asarray(pixels, dtype=np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise UsageError(f"rgbe.write(): image must have shape (H, W, 3), got {img.shape}")
    img = np.maximum(img, 0.0)  # RGBE has no negative values
    v = img.max(axis=2).astype(np.float64)
    mant, exp = np.frexp(v)
    ok = v >= 1e-32
    scale = np.where(ok, mant * 256.0 / np.where(ok, v, 1.0), 0.0)
    rgbe = np.zeros(img.shape[:2] + (4,), np.uint8)
    rgbe[..., :3] = np.floor(img * scale[..., None]).clip(0, 255).astype(np.uint8)
    rgbe[..., 3] = np.where(ok, exp + 128, 0).clip(0, 255).astype(np.uint8)
    h, w = img.shape[:2]
    header = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n" + f"-Y {h} +X {w}\n".encode()
    with atomic_path(path, suffix=".hdr") as tmp:
        with open(tmp, "wb") as fh:
            fh.write(header)
            fh.write(np.ascontiguousarray(rgbe).tobytes())

"""PNG files: 8- and 16-bit sRGB maps read exactly as Mitsuba reads them, and 8-bit previews
written for a person to look at (the :mod:`shbake.images` format ``png``).

**Reading** (:func:`read`) is header first and checks the whole container before the pixels
are decoded by Mitsuba's own ``Bitmap`` (:func:`shbake.ldr.decode`):

1. the signature and ``IHDR`` (:func:`parse_header`: width, height, bit depth, colour type,
   interlace; every value libpng would refuse or warn about is refused here by name) are shown
   to ``check`` (the pixel limit, the layout's size rules) before anything else is read;
2. every chunk is walked: its length within the file, a type of four letters, its CRC; ``PLTE``
   where a palette image needs it, consecutive ``IDAT`` chunks, ``IEND`` at the end; an unknown
   critical chunk is refused by name;
3. the ``IDAT`` stream is inflated (zlib, output counted and dropped, 1 MiB at a time) and must
   hold exactly the image's filtered rows (Adam7 passes too), ending with the last ``IDAT``;
4. Mitsuba decodes the image chunks alone (``IHDR``, ``PLTE`` of a palette image, ``IDAT``,
   ``IEND``).  It ignores every ancillary chunk (``gAMA``, ``cHRM``, ``sRGB``, ``iCCP``, ``sBIT``,
   ``tRNS``: the alpha it adds is dropped), so the pixels are those it reads from the whole
   file, and libpng has nothing left to warn about: its warnings would go to Mitsuba's log on
   stdout, and nothing here redirects the process's descriptors.

A damaged file (truncated, a bad CRC, corrupt or extra image data) is refused in one line,
naming the file; its values are sRGB-decoded to linear as Mitsuba does, and its ``source``
notes that it has no dynamic range (:mod:`shbake.ldr`).

**Writing** (:func:`write`) is a preview: 8-bit sRGB, tone-mapped by :data:`TONE_MAP`, which
is written into every preview's text chunk (key :data:`TEXT_KEY`) with the exposure it used:

1. exposure k = 0.9 / (the 99th percentile of the Rec.709 luminance of the finite pixels),
   k = 1 where that percentile is not positive;
2. each channel v = k · x, with negative and non-finite values set to 0, clipped to [0, 1];
3. sRGB-encoded (IEC 61966-2-1) and rounded to 8 bits: round(255 · srgb(v)).

A preview read back is the tone-mapped picture, not the lighting it was made from
(:data:`WRITES_PREVIEWS`: ``convert`` into a folder writes a PNG input's map as EXR).
``sheet.png`` (:mod:`shbake.sheet`) draws with the same exposure rule and curve and is written by
:func:`write_8bit`.

References
----------
[1] W3C, Portable Network Graphics (PNG) Specification (Third Edition), 2025: chunk layout,
    IHDR, Adam7, the CRC and the zlib datastream.
[2] libpng 1.6 ``png_check_IHDR``: the IHDR values it refuses or warns about, and its default
    user limit of 1,000,000 columns and rows.
"""

from __future__ import annotations

import os
import struct
import zlib

import numpy as np

from . import ldr
from .atomic import atomic_path
from .color import luminance, srgb_encode
from .errors import InputError, UsageError
from .images import Header, Image
from .provenance import Source

#: What :func:`write` writes: a tone-mapped picture, not the lighting (read back, it is the
#: picture); :func:`shbake.images.writes_lighting` asks this.
WRITES_PREVIEWS = True

#: The text chunk's key.
TEXT_KEY = "tonemap"
#: The luminance percentile that maps to :data:`WHITE`.
PERCENTILE = 99.0
WHITE = 0.9
TONE_MAP = (f"linear Rec.709 RGB times exposure k = {WHITE} / (the {PERCENTILE:g}th percentile of "
            f"the finite pixels' Rec.709 luminance; k = 1 if that is not positive); negative and "
            f"non-finite values set to 0; clipped to [0, 1]; sRGB-encoded (IEC 61966-2-1); "
            f"rounded to 8 bits")


def exposure(pixels) -> float:
    """The tone map's exposure k for (..., 3) linear pixels (:data:`TONE_MAP`)."""
    lum = luminance(pixels).ravel()
    lum = lum[np.isfinite(lum)]
    ref = float(np.percentile(lum, PERCENTILE)) if lum.size else 0.0
    return WHITE / ref if ref > 0 else 1.0


def tone_map(pixels, k: float | None = None) -> np.ndarray:
    """(H, W, 3) linear pixels → (H, W, 3) uint8 sRGB by :data:`TONE_MAP` (``k``: the
    exposure, default :func:`exposure`)."""
    img = np.asarray(pixels, dtype=np.float64)
    k = exposure(img) if k is None else k
    v = np.where(np.isfinite(img), np.maximum(img, 0.0), 0.0) * k
    return np.round(255.0 * srgb_encode(v)).astype(np.uint8)


def write_8bit(path, image: np.ndarray, text: dict | None = None) -> None:
    """Write an (H, W, 3) uint8 image as an RGB PNG atomically, with ``text`` chunks."""
    from PIL import Image
    from PIL.PngImagePlugin import PngInfo

    data = np.ascontiguousarray(image, dtype=np.uint8)
    info = PngInfo()
    for key, value in (text or {}).items():
        info.add_text(key, value)
    with atomic_path(path, suffix=".png") as tmp:
        Image.fromarray(data, "RGB").save(tmp, format="PNG", pnginfo=info)


def write(path, pixels, attributes: dict | None = None, pixel_type: str = "float32") -> None:
    """The :mod:`shbake.images` protocol's writer: a tone-mapped preview (``attributes`` and
    ``pixel_type``, an EXR's, do not apply to an 8-bit preview)."""
    img = np.asarray(pixels)
    if img.ndim != 3 or img.shape[2] != 3:
        raise UsageError(f"png.write(): image must have shape (H, W, 3), got {img.shape}")
    k = exposure(img)
    write_8bit(path, tone_map(img, k), {TEXT_KEY: f"{TONE_MAP}; in this file k = {k:.9g}",
                                        "Software": "shbake"})


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------
#: The PNG signature [1].
SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: Signature + IHDR (length, type, 13 bytes, CRC): the header :func:`parse_header` reads.
HEADER_BYTES = 33
#: libpng's default user limit on columns and rows [2]: larger files are refused by it.
LIBPNG_MAX_SIDE = 1_000_000
#: Colour type -> (name, samples per pixel, allowed bit depths) [1, Table 11.1].
COLOUR_TYPES = {0: ("Y", 1, (1, 2, 4, 8, 16)), 2: ("RGB", 3, (8, 16)),
                3: ("palette", 1, (1, 2, 4, 8)), 4: ("YA", 2, (8, 16)), 6: ("RGBA", 4, (8, 16))}
#: Adam7 passes: (first column, first row, column step, row step) [1, 8.2].
ADAM7 = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2),
         (0, 1, 1, 2))
#: The ``IEND`` chunk, which is always these 12 bytes.
IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"
#: Inflated bytes looked at per step while the image data is checked (then dropped).
INFLATE_BLOCK = 1 << 20


def parse_header(path: str, head: bytes) -> Header:
    """The :class:`~shbake.images.Header` of a PNG file from its first :data:`HEADER_BYTES`
    bytes (signature and ``IHDR``): ``attributes`` has ``bit_depth``, ``colour_type`` (Y, RGB,
    palette, YA, RGBA) and ``interlace`` (none, adam7).

    Raises
    ------
    InputError
        A short file, a first chunk that is not a sound ``IHDR`` (its CRC included), or a value
        libpng refuses or warns about [2]: a side of 0 or over 1,000,000, a bit depth the colour
        type does not have, a compression, filter or interlace method other than the standard's.
    """
    if not head.startswith(SIGNATURE):
        raise InputError(f"{path}: not a PNG file (bad signature)")
    if len(head) < HEADER_BYTES:
        raise InputError(f"{path}: truncated PNG ({len(head)} bytes: no complete IHDR chunk)")
    length, kind = struct.unpack_from(">I4s", head, 8)
    if kind != b"IHDR" or length != 13:
        raise InputError(f"{path}: corrupt PNG (its first chunk is {kind!r} of {length} bytes, "
                         f"not a 13-byte IHDR)")
    if zlib.crc32(head[12:29]) != struct.unpack_from(">I", head, 29)[0]:
        raise InputError(f"{path}: corrupt PNG (its IHDR chunk fails its CRC)")
    w, h, depth, ctype, comp, filt, interlace = struct.unpack_from(">IIBBBBB", head, 16)
    bad = f"{path}: PNG IHDR"
    for side, v in (("width", w), ("height", h)):
        if v == 0:
            raise InputError(f"{bad} has {side} 0")
        if v > LIBPNG_MAX_SIDE:
            raise InputError(f"{bad} has {side} {v}, over libpng's limit of {LIBPNG_MAX_SIDE} "
                             f"(Mitsuba cannot read it)")
    if ctype not in COLOUR_TYPES:
        raise InputError(f"{bad} has colour type {ctype} (PNG's are 0, 2, 3, 4 and 6)")
    name, _, depths = COLOUR_TYPES[ctype]
    if depth not in depths:
        raise InputError(f"{bad} has bit depth {depth}, which colour type {ctype} ({name}) does "
                         f"not have ({', '.join(map(str, depths))})")
    for what, v, ok in (("compression", comp, (0,)), ("filter", filt, (0,)),
                        ("interlace", interlace, (0, 1))):
        if v not in ok:
            raise InputError(f"{bad} has {what} method {v} (the standard's: "
                             f"{' or '.join(map(str, ok))})")
    return Header(path=path, format="png", width=w, height=h,
                  attributes={"bit_depth": depth, "colour_type": name,
                              "interlace": "adam7" if interlace else "none"})


def filtered_size(header: Header) -> int:
    """Bytes of the image's filtered rows (a filter byte + the packed samples per row, per
    Adam7 pass when interlaced [1, 7.2, 8.2]): what its ``IDAT`` stream inflates to."""
    a = header.attributes
    bits = a["bit_depth"] * COLOUR_TYPES[next(k for k, v in COLOUR_TYPES.items()
                                              if v[0] == a["colour_type"])][1]

    def rows(w: int, h: int) -> int:
        return h * (1 + (w * bits + 7) // 8) if w > 0 and h > 0 else 0

    w, h = header.width, header.height
    if a["interlace"] == "none":
        return rows(w, h)
    return sum(rows(-(-(w - x0) // dx), -(-(h - y0) // dy)) for x0, y0, dx, dy in ADAM7)


def _image_chunks(path: str, data: bytes, header: Header) -> bytes:
    """The checked file's image chunks (signature, IHDR, a palette image's PLTE, the IDATs,
    IEND): what Mitsuba decodes (module docstring, steps 2-4)."""
    n, pos, view = len(data), 8, memoryview(data)
    palette = header.attributes["colour_type"] == "palette"
    plte, idats, idat_ended, ended = None, [], False, False
    corrupt, truncated = f"{path}: corrupt PNG", f"{path}: truncated PNG"
    while pos < n:
        if pos + 12 > n:
            raise InputError(f"{truncated} (it ends inside a chunk header at byte {pos})")
        length, kind = struct.unpack_from(">I4s", data, pos)
        if not all(65 <= c <= 90 or 97 <= c <= 122 for c in kind):
            raise InputError(f"{corrupt} (the chunk at byte {pos} has no valid type: {kind!r})")
        name, end = kind.decode("ascii"), pos + 12 + length
        if length > 0x7FFFFFFF:
            raise InputError(f"{corrupt} (its {name} chunk at byte {pos} declares {length} bytes)")
        if end > n:
            raise InputError(f"{truncated} (its {name} chunk at byte {pos} needs {length} bytes, "
                             f"{n - pos - 12} are left)")
        if zlib.crc32(view[pos + 4:end - 4]) != struct.unpack_from(">I", data, end - 4)[0]:
            raise InputError(f"{corrupt} (its {name} chunk at byte {pos} fails its CRC)")
        if pos == 8:
            pass  # the IHDR, read by parse_header
        elif kind == b"IHDR":
            raise InputError(f"{corrupt} (a second IHDR chunk at byte {pos})")
        elif kind == b"IEND":
            ended = True
            break
        elif kind == b"IDAT":
            if idat_ended:
                raise InputError(f"{corrupt} (its IDAT chunks are not consecutive: another one "
                                 f"at byte {pos})")
            idats.append((pos, end))
        else:
            idat_ended = bool(idats)
            if kind == b"PLTE" and palette:
                if idats or plte is not None:
                    raise InputError(f"{corrupt} (a PLTE chunk at byte {pos} "
                                     f"{'after the image data' if idats else 'twice'})")
                if length == 0 or length % 3 or length > 768:
                    raise InputError(f"{corrupt} (its PLTE chunk has {length} bytes, not 1 to "
                                     f"256 RGB entries)")
                plte = (pos, end)
            elif kind != b"PLTE" and not kind[0] & 0x20:  # an unknown critical chunk
                raise InputError(f"{corrupt} (unknown critical chunk {name} at byte {pos}, "
                                 f"which libpng refuses)")
        pos = end
    if not ended:
        raise InputError(f"{truncated} (no IEND chunk in its {n} bytes)")
    if not idats:
        raise InputError(f"{corrupt} (no IDAT chunk: no image data)")
    if palette and plte is None:
        raise InputError(f"{corrupt} (a palette image without a PLTE chunk)")
    _check_image_data(path, view, idats, filtered_size(header))
    parts = [data[:HEADER_BYTES]] + ([data[plte[0]:plte[1]]] if plte else [])
    return b"".join(parts + [data[a:b] for a, b in idats] + [IEND])


def _check_image_data(path: str, view: memoryview, idats: list, expected: int) -> None:
    """The IDAT stream inflates to exactly ``expected`` bytes and ends with the last IDAT
    (libpng's "Not enough image data" is an error, its "Too much image data" and "Extra
    compressed data" are warnings Mitsuba would print)."""
    z, total = zlib.decompressobj(), 0
    bad = f"{path}: corrupt PNG (its image data"
    try:
        for a, b in idats:
            data = view[a + 8:b - 4]
            if z.eof:
                if len(data):
                    raise InputError(f"{bad} goes on after its zlib stream ends)")
                continue
            while True:
                out = z.decompress(data, INFLATE_BLOCK)
                total += len(out)
                if total > expected:
                    raise InputError(f"{bad} inflates to more than the {expected} bytes of its "
                                     f"{'rows' if expected else 'empty image'})")
                data = z.unconsumed_tail
                if z.eof or (not data and len(out) < INFLATE_BLOCK):
                    break
            if z.eof and z.unused_data:
                raise InputError(f"{bad} goes on after its zlib stream ends)")
    except zlib.error as e:
        raise InputError(f"{bad} does not inflate: {' '.join(str(e).split())})") from None
    if not z.eof or total < expected:
        raise InputError(f"{bad} ends early: {total} of {expected} bytes; truncated or corrupt)")


#: Bytes beside the image data a PNG read once may hold (ancillary chunks: text, ICC profiles).
ANCILLARY_ALLOWANCE = 16 << 20


def extent(name: str, head: bytes, complete: bool):
    """(width, height, most bytes of the file) from its first bytes, for an input read once
    (a pipe: :func:`shbake.images.read_image`): the image data at most twice its filtered rows
    (deflate's stored blocks add 5 bytes per 64 KiB; twice is headroom for any encoder's chunk
    framing) plus :data:`ANCILLARY_ALLOWANCE`."""
    header = parse_header(name, head)
    return header.width, header.height, 2 * filtered_size(header) + ANCILLARY_ALLOWANCE


def read(path, layer: str | None = None, check=None) -> Image:
    """Decode a PNG file header first (the :mod:`shbake.images` format protocol): checked as the
    module docstring says, then decoded by ``mi.Bitmap`` and converted to linear float32 as
    Mitsuba's envmap converts it (:func:`shbake.ldr.decode`).

    Raises
    ------
    InputError
        ``layer`` (PNG files have none), a header :func:`parse_header` refuses, a damaged file,
        or one ``check`` refuses (before the pixels are read).
    """
    path = os.fspath(path)
    if layer is not None:
        raise InputError(f"{path}: PNG files have no layers (layer={layer})")
    try:
        with open(path, "rb") as fh:
            head = fh.read(HEADER_BYTES)
            header = parse_header(path, head)
            if check is not None:
                check(header)
            data = head + fh.read()
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})") from None
    del head
    return _decoded(path, data, header)


def decode(name: str, data: bytes, layer: str | None = None, check=None) -> Image:
    """Decode a PNG file's bytes (an input read once, :func:`shbake.images.read_image`) as
    :func:`read` decodes a file; ``name`` is what messages and ``source`` call it."""
    if layer is not None:
        raise InputError(f"{name}: PNG files have no layers (layer={layer})")
    header = parse_header(name, data[:HEADER_BYTES])
    if check is not None:
        check(header)
    return _decoded(name, data, header)


def _decoded(path: str, data: bytes, header: Header) -> Image:
    """The Image of a checked PNG file's bytes (its header shown to the size checks)."""
    image = _image_chunks(path, data, header)
    del data  # the file's bytes: only its image chunks are decoded
    pixels = ldr.decode(path, image, "PNG")
    assert pixels.shape == (header.height, header.width, 3), (pixels.shape, header)
    a = header.attributes
    bits = 16 if a["bit_depth"] == 16 else 8
    src = Source(path=path, format="png", channels=a["colour_type"], pixel_type=f"uint{bits}",
                 compression="deflate, Adam7" if a["interlace"] == "adam7" else "deflate",
                 dynamic_range=ldr.note(bits, "PNG"), width=header.width, height=header.height)
    return Image(pixels=pixels, source=src, header=header)


def preview_note(path) -> str | None:
    """The tone map note of a PNG that shbake wrote as a preview (its :data:`TEXT_KEY` text
    chunk), or None for any other file: a preview's pixels are that picture, not radiance."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            return (getattr(im, "text", None) or {}).get(TEXT_KEY)
    except Exception:  # not a PNG Pillow reads: not a preview (the reader says what it is)
        return None

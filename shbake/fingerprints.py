"""What a batch knows about the outputs it wrote before: ``bake_many(skip_unchanged=True)``.

An output is *unchanged* when a bake now would write the bytes it holds.  That is known without
baking from a **fingerprint**: SHA-256 over

* the input file's bytes (its content, not its mtime: a file touched or copied with the same
  bytes is unchanged, one edited in place with its mtime put back is not);
* the input's path as given (the JSON records it as ``source.path``);
* every option of :func:`shbake.bake` (:func:`fingerprint` takes them all, so an option added
  later counts without a change here), the pixel limit (it decides a refusal), the variant that
  bakes (``source.variant``) and shbake's version (``shbake_version``).  The thread count does
  not count: outputs are the same bytes whatever runs them.

The fingerprints live beside the outputs, in one sidecar per output folder, :data:`MANIFEST`
(strict JSON, ``shbake.fingerprints/1``), so the coefficient files are exactly the bytes a bake
without the flag writes.  Each entry holds the fingerprint *and* the SHA-256 of the output it
describes: an output edited, replaced or removed since is baked again, never trusted.  The
sidecar is written (atomically, after the outputs) only by a batch that skips; a folder without
one, or with an unreadable one, is baked in full; and a stale entry can only cost a bake.
"""

from __future__ import annotations

import hashlib
import json
import os

from ._version import __version__
from .atomic import write_text
from .jsonio import strict_dumps

#: The sidecar in an output folder (no ``.json`` suffix: no input's ``<stem>.json`` is it).
MANIFEST = ".shbake-fingerprints"
FORMAT = "shbake.fingerprints/1"
_CHUNK = 1 << 20


def file_sha256(path) -> str:
    """The SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def fingerprint(path: str, content_sha256: str, options: dict, max_pixels: int,
                variant: str) -> str:
    """The fingerprint of a bake (module docstring): input bytes, path, options, pixel limit,
    variant and version (hex SHA-256)."""
    what = {"input": os.fspath(path), "input_sha256": content_sha256,
            "options": {k: options[k] for k in sorted(options)}, "max_pixels": max_pixels,
            "variant": variant, "shbake_version": __version__}
    text = json.dumps(what, sort_keys=True, default=repr)  # an odd option value: its repr
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def read(folder) -> dict:
    """{output file name: {"fingerprint", "output_sha256"}} from ``folder``'s sidecar; empty
    where there is none or it cannot be read (everything is then baked)."""
    try:
        with open(os.path.join(os.fspath(folder), MANIFEST), encoding="utf-8") as fh:
            data = json.load(fh)
    except (OSError, UnicodeDecodeError, ValueError):
        return {}
    files = data.get("files") if isinstance(data, dict) and data.get("format") == FORMAT else None
    if not isinstance(files, dict):
        return {}
    return {k: v for k, v in files.items() if isinstance(v, dict)
            and isinstance(v.get("fingerprint"), str) and isinstance(v.get("output_sha256"), str)}


def write(folder, entries: dict) -> None:
    """Write ``folder``'s sidecar atomically: {output file name: {"fingerprint",
    "output_sha256"}}."""
    write_text(os.path.join(os.fspath(folder), MANIFEST),
               strict_dumps({"format": FORMAT, "files": dict(sorted(entries.items()))},
                            indent=1) + "\n")


def unchanged(output: str, expected: dict | None, now: str) -> bool:
    """Whether ``output`` is what a bake with fingerprint ``now`` would write: the sidecar's
    entry for it (``expected``) has that fingerprint and the file still has the bytes recorded."""
    if not expected or expected.get("fingerprint") != now:
        return False
    try:
        return file_sha256(output) == expected.get("output_sha256")
    except OSError:
        return False

"""Atomic outputs: write to a temporary file in the target folder, then rename into place.

A failure or an interrupt (KeyboardInterrupt, or SIGTERM turned into one by the command line)
never leaves a partial file under the target name and never destroys an existing file.
"""

from __future__ import annotations

import contextlib
import os
import tempfile

from .errors import OutputError


def check_writable(path) -> str:
    """The folder of ``path`` if a file can be written there; else OutputError, in one line."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise OutputError(f"{path}: cannot write (is a directory)")
    if not os.path.isdir(folder):
        raise OutputError(f"{path}: cannot write (folder {folder} does not exist)")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"{path}: cannot write (no write permission in {folder})")
    return folder


def make_folder(folder) -> str:
    """Create an output folder whose parent exists (an existing folder is fine)."""
    folder = os.fspath(folder)
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise OutputError(f"{folder}: not a folder")
    parent = os.path.dirname(os.path.abspath(folder))
    if not os.path.isdir(parent):
        raise OutputError(f"{folder}: cannot create (folder {parent} does not exist)")
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as e:
        raise OutputError(f"{folder}: cannot create ({e.strerror})") from None
    return folder


@contextlib.contextmanager
def atomic_path(path, suffix: str = ""):
    """Yield a temporary path next to ``path``; rename it to ``path`` if the block succeeds."""
    path = os.fspath(path)
    folder = check_writable(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".tmp" + suffix,
                                   dir=folder)
    except OSError as e:
        raise OutputError(f"{path}: cannot write ({e.strerror})") from None
    os.close(fd)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; outputs get the usual mode
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_text(path, text: str) -> None:
    """Write text atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)

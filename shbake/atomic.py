"""Atomic outputs: write to a temporary file in the target folder, then rename into place.

A failure or an interrupt (KeyboardInterrupt, or SIGTERM turned into one by the command line)
never leaves a partial file under the target name and never destroys an existing file.

* Only regular files are ever replaced: an output that is a symbolic link is written through to
  the file it names (the link stays a link); a device node, a FIFO or a socket is refused.
* A replaced file keeps its permission bits; a new file gets the usual mode (0666 & ~umask).
* The temporary name stays within the file system's name limit, so any name that the file
  system takes works as an output.
* :func:`check_distinct` refuses, before any work, an output that is also an input or two
  outputs on one path.
* Several outputs that belong together (a bake's JSON and irradiance map, a compare report,
  six cube faces) are one set, :func:`files`: all are staged, and all are renamed into place
  only once every one is written; a failure leaves the old set, all of it.
* Folders, one rule for every output (:func:`output_paths`, :func:`make_folder`): an output
  that ends in ``/`` or is an existing folder is a folder, which receives ``<stem><extension>``
  per input; several inputs need one.  A missing output folder, or a missing parent folder of an
  output file, is created with its parents when the output is written (and removed again, if
  still empty, when that write fails); :func:`check_writable` checks, before any work, that it
  can be.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile

from .errors import InputError, OutputError, UsageError


def _kind(mode: int) -> str:
    return ("a directory" if stat.S_ISDIR(mode) else "a character device" if stat.S_ISCHR(mode)
            else "a block device" if stat.S_ISBLK(mode) else "a FIFO" if stat.S_ISFIFO(mode)
            else "a socket" if stat.S_ISSOCK(mode) else "not a regular file")


def target(path) -> str:
    """The file an output really replaces: a symbolic link's target (written through)."""
    path = os.fspath(path)
    return os.path.realpath(path) if os.path.islink(path) else path


def check_writable(path) -> str:
    """The folder of ``path`` if a file can be written there (the folder exists, or can be
    created: its nearest existing ancestor is a folder with write permission); else
    OutputError, in one line."""
    shown = os.fspath(path)
    path = target(shown)
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.exists(path):
        mode = os.stat(path).st_mode
        if not stat.S_ISREG(mode):
            raise OutputError(f"{shown}: cannot write (is {_kind(mode)}; shbake replaces only "
                              f"regular files)")
    _check_creatable(folder, shown)
    return folder


def _check_creatable(folder: str, shown: str) -> None:
    """OutputError unless ``folder`` exists or can be made: its nearest existing ancestor is a
    folder in which this process may create entries."""
    existing = folder
    while not os.path.lexists(existing) and os.path.dirname(existing) != existing:
        existing = os.path.dirname(existing)
    if not os.path.isdir(existing):
        raise OutputError(f"{shown}: cannot write ({existing} is not a folder)")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError(f"{shown}: cannot write (no write permission in {existing})")


def is_folder(output) -> bool:
    """Whether an output names a folder: it ends in a path separator (``out/``), or it is an
    existing folder."""
    text = os.fspath(output)
    return text.endswith(("/", os.sep)) or os.path.isdir(text)


#: Extensions of files that are not text: an output of text (JSON, a shader, a glTF) or of a
#: probe grid (.npz) is refused under one of them (its name would not say what it is).
BINARY_EXTENSIONS = (".exr", ".hdr", ".pic", ".rgbe", ".png", ".jpg", ".jpeg", ".tif", ".tiff",
                     ".bmp", ".webp", ".ktx", ".ktx2", ".dds", ".npz")
#: Extensions of the text files shbake writes (coefficients, export targets).
TEXT_EXTENSIONS = (".json", ".gltf", ".txt", ".glsl", ".hlsl")


def check_extension(output, extension: str, name: str = "output") -> None:
    """Refuse a file output whose extension says another kind of file than it will be: text
    (``extension`` one of :data:`TEXT_EXTENSIONS`) under an image's or a grid's extension, or
    a grid (``.npz``) under any other known extension.

    Raises
    ------
    UsageError
        The mismatch, naming the parameter ``name``.
    """
    own = os.path.splitext(os.fspath(output))[1].lower()
    if not own or own == extension:
        return
    text = extension in TEXT_EXTENSIONS
    if (text and own in BINARY_EXTENSIONS) or (
            extension == ".npz" and own in BINARY_EXTENSIONS + TEXT_EXTENSIONS):
        what = "a probe grid (.npz)" if extension == ".npz" else f"text ({extension})"
        raise UsageError(f"{os.fspath(output)}: {name}= ends in {own}, but the file is {what}: "
                         f"name it {os.path.splitext(os.fspath(output))[0]}{extension}")


def output_paths(inputs, output, extension: str, name: str = "output") -> list:
    """Where each input's output goes, by the one rule every command follows.

    Parameters
    ----------
    inputs : list
        The inputs' paths (a name alone for one with no file, such as the default sky).
    output : str or os.PathLike
        A file (one input only), or a folder (:func:`is_folder`) that receives
        ``<stem><extension>`` per input.
    extension : str
        The outputs' extension in a folder (``.json``).
    name : str
        The parameter that set ``output``, for the messages.

    Returns
    -------
    list of str
        One output path per input, in order.

    Raises
    ------
    UsageError
        Several inputs and ``output`` is not a folder (checked before any work).
    InputError
        Two inputs with one stem would write one output.
    """
    inputs = [os.fspath(p) for p in inputs]
    output = os.fspath(output)
    if not is_folder(output):
        if len(inputs) > 1:
            raise UsageError(f"several inputs need {name}=OUTPUT_FOLDER (a folder: ending in / "
                             f"or existing), got {output}")
        check_extension(output, extension, name)
        return [output]
    outs, seen = [], {}
    for p in inputs:
        stem = os.path.splitext(os.path.basename(p.rstrip("/" + os.sep)))[0]
        if stem in seen:
            raise InputError(f"{p}: same output name as {seen[stem]} ({stem}{extension} in "
                             f"{output})")
        seen[stem] = p
        outs.append(os.path.join(output, stem + extension))
    return outs
def check_distinct(outputs, inputs=()) -> None:
    """Refuse, before any work, an output that is also an input or two outputs on one path.

    Parameters
    ----------
    outputs : dict
        Option name (``-o``, ``--irradiance-map``) → path (None entries are skipped).
    inputs : iterable
        Input paths.

    Raises
    ------
    UsageError
        The message names the options and the path.
    """
    def key(p):
        return os.path.realpath(os.fspath(p))

    ins = {key(p): os.fspath(p) for p in inputs if p is not None}
    seen = {}
    for name, path in outputs.items():
        if path is None:
            continue
        k = key(path)
        if k in ins:
            raise UsageError(f"{os.fspath(path)}: {name} is also an input; choose another output")
        if k in seen:
            raise UsageError(f"{os.fspath(path)}: {seen[k]} and {name} name one file")
        seen[k] = name


def make_folder(folder) -> list:
    """Create an output folder and its missing parents (an existing folder is fine).

    Returns
    -------
    list of str
        The folders this call created, outermost first (for :func:`remove_folders`).

    Raises
    ------
    OutputError
        ``folder`` or an ancestor is not a folder, or it cannot be created.
    """
    folder = os.fspath(folder)
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise OutputError(f"{folder}: not a folder")
    full = os.path.abspath(folder)
    missing = []
    while not os.path.lexists(full) and os.path.dirname(full) != full:
        missing.append(full)
        full = os.path.dirname(full)
    if not missing:
        return []
    _check_creatable(missing[0], folder)
    created = []
    try:
        for f in reversed(missing):
            os.mkdir(f)
            created.append(f)
    except OSError as e:
        remove_folders(created)
        raise OutputError(f"{folder}: cannot create ({e.strerror})") from None
    return created


def remove_folders(created) -> None:
    """Remove folders :func:`make_folder` created, innermost first, where they are empty."""
    for f in reversed(list(created)):
        with contextlib.suppress(OSError):
            os.rmdir(f)


def stage(path, suffix: str = "") -> str:
    """A new temporary file next to ``path`` (the first half of an atomic write): ``commit``
    renames it over ``path``, ``discard`` removes it."""
    shown = os.fspath(path)
    folder = check_writable(shown)
    base = os.path.basename(target(shown))[:96]  # the temporary name stays within NAME_MAX
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{base}.", suffix=".tmp" + suffix[:32], dir=folder)
    except OSError as e:
        raise OutputError(f"{shown}: cannot write ({e.strerror})") from None
    os.close(fd)
    return tmp


def same_bytes(a, b) -> bool:
    """Whether two files hold the same bytes (a missing or unreadable one: False)."""
    try:
        if os.path.getsize(a) != os.path.getsize(b):
            return False
        with open(a, "rb") as fa, open(b, "rb") as fb:
            while True:
                ca, cb = fa.read(1 << 20), fb.read(1 << 20)
                if ca != cb:
                    return False
                if not ca:
                    return True
    except OSError:
        return False


def commit(tmp: str, path, keep_identical: bool = False) -> bool:
    """Rename a staged file over ``path`` (a symbolic link is written through); a replaced
    file keeps its permission bits, a new one gets the usual mode (mkstemp makes 0600).

    With ``keep_identical``, an existing file that already holds the staged bytes is left as it
    is (same inode, same mtime: a pipeline that watches it sees nothing change) and the staged
    file is removed.  Returns whether ``path`` was replaced."""
    path = target(path)
    if keep_identical and same_bytes(tmp, path):
        discard(tmp)
        return False
    if os.path.isfile(path):
        mode = stat.S_IMODE(os.stat(path).st_mode)
    else:
        umask = os.umask(0)
        os.umask(umask)
        mode = 0o666 & ~umask
    os.chmod(tmp, mode)
    os.replace(tmp, path)
    return True


def discard(tmp: str) -> None:
    """Remove a staged file (nothing if it is gone)."""
    with contextlib.suppress(OSError):
        os.unlink(tmp)


@contextlib.contextmanager
def files(paths: dict, folder=None, suffix: str | None = None):
    """Write a set of outputs as one: stage every file, commit them all only if the block succeeds.

    Parameters
    ----------
    paths : dict
        Key → output path; None entries are skipped.
    folder : str or os.PathLike, optional
        Create this folder first (with its parents); the outputs' own folders are created too.
        A folder this call created is removed again on a failure (if nothing else is in it).
    suffix : str, optional
        The staged files' suffix (default: each output's own extension).

    Yields
    ------
    dict
        The same keys → staged temporary files (next to their outputs), for the block to write.

    Raises
    ------
    OutputError
        A file cannot be staged or written (an OSError in the block: ENOSPC, EFBIG, EIO...),
        naming the output, never a staged file: the one an error names, else the only output,
        else ``folder``, else all of them.  On it, or on any other exception or an interrupt,
        every staged file is discarded and the old outputs are untouched.
    """
    shown = {k: os.fspath(p) for k, p in paths.items() if p is not None}
    created, staged = [], {}
    try:
        if folder is not None:
            created += make_folder(folder)
        for p in shown.values():
            check_writable(p)  # every output's folder can be made before any is
        for p in shown.values():
            created += make_folder(os.path.dirname(os.path.abspath(target(p))))
        for k, p in shown.items():
            staged[k] = stage(p, os.path.splitext(p)[1] if suffix is None else suffix)
        try:
            yield dict(staged)
        except (OSError, OutputError) as e:  # while writing: the old files are untouched
            raise _named(e, {staged[k]: shown[k] for k in staged}, folder) from None
        for k, tmp in staged.items():
            commit(tmp, shown[k])
    except BaseException:
        for tmp in staged.values():
            discard(tmp)  # a committed one is gone already
        remove_folders(created)  # only if empty: never an output committed before a failure
        raise


def _named(e: BaseException, outputs: dict, folder) -> OutputError:
    """The OutputError for ``e`` raised while writing staged files (``outputs``: staged file →
    output), naming outputs where ``e`` named a staged file (a writer that is itself atomic
    names the path it was given: the staged one)."""
    if isinstance(e, OutputError):
        text = str(e)
        for tmp, path in outputs.items():
            text = text.replace(tmp, path)
        return e if text == str(e) else OutputError(text)
    if getattr(e, "filename", None) in outputs:
        name = outputs[e.filename]
    elif len(outputs) == 1 or folder is None:
        name = ", ".join(outputs.values())
    else:
        name = os.fspath(folder)
    return OutputError(f"{name}: cannot write ({e.strerror or e})")


@contextlib.contextmanager
def atomic_path(path, suffix: str = ""):
    """Yield a temporary path next to ``path``; rename it to ``path`` if the block succeeds
    (:func:`files` of one file)."""
    with files({"path": path}, suffix=suffix) as staged:
        yield staged["path"]


def write_text(path, text: str) -> None:
    """Write text atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)


def fill(tmp: str, text: str, path) -> None:
    """Write text into a file :func:`stage` made for ``path`` (its commit or discard is the
    caller's: a batch commits its staged files as one set); OutputError names ``path``."""
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
    except OSError as e:
        raise OutputError(f"{os.fspath(path)}: cannot write ({e.strerror or e})") from None

"""Dr.Jit backend selection, the libLLVM guard, and the lock that serializes kernels.

* Dr.Jit 1.5's LLVM backend aborts the whole process ("LLVM ERROR: Cannot select ... fmaximum")
  with libLLVM 14, 15 and 16 (Debian 12's defaults).  libLLVM 19 works.  :func:`arrays` checks
  ``drjit.detail.llvm_version()`` before shbake's first kernel and raises :class:`BackendError`
  with what to install instead of letting the process abort.
* The variant comes from the settings in force (:mod:`shbake.settings`: ``--variant``,
  :func:`set_variant`, or ``SHBAKE_VARIANT`` when nothing else set it); by default (``auto``)
  ``cuda_ad_rgb`` where Dr.Jit finds a CUDA GPU, else ``llvm_ad_rgb``.  Nothing needs CUDA.
* Dr.Jit gives wrong symbolic sums when several Python threads record kernels at once, so every
  public entry point that runs kernels holds :data:`LOCK` (see :func:`serialized`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import re
import threading
from types import SimpleNamespace

from . import settings as st
from .errors import UsageError

#: Lowest libLLVM major version Dr.Jit 1.5 is known to work with here (14-16 abort).
MIN_LLVM_MAJOR = 19
VARIANTS = ("llvm_ad_rgb", "cuda_ad_rgb")

#: Serializes every call that records or launches Dr.Jit kernels.
LOCK = threading.RLock()

_variant: str | None = None
_arrays: SimpleNamespace | None = None
_loader: threading.Thread | None = None
#: True inside :func:`start_while_decoding` (per thread: set by bake() around its file read).
_overlap = threading.local()


class BackendError(RuntimeError):
    """The Dr.Jit backend cannot run here (missing or unsupported libLLVM, no CUDA)."""


def serialized(fn):
    """Decorator: run fn while holding :data:`LOCK`."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with LOCK:
            return fn(*args, **kwargs)

    return wrapper


def variant() -> str:
    """The Mitsuba/Dr.Jit variant shbake uses (``auto`` resolved).

    Returns
    -------
    str
        ``llvm_ad_rgb`` or ``cuda_ad_rgb``.

    Raises
    ------
    BackendError
        libLLVM cannot be used (checked while resolving ``auto``).
    """
    global _variant
    if _variant is None:
        _variant = _resolve(st.current().variant)
    return _variant


def _resolve(name: str) -> str:
    name = "cuda_ad_rgb" if name == "auto" and _has_cuda() else \
        "llvm_ad_rgb" if name == "auto" else name
    assert name in VARIANTS, name  # Settings validated it
    return name


def _has_cuda() -> bool:
    """Whether Dr.Jit finds a CUDA device (the libLLVM name check runs first: importing drjit
    starts its LLVM backend too)."""
    _check_llvm_name()
    import drjit as dr

    return bool(dr.has_backend(dr.JitBackend.CUDA))


def configure(settings=None, **changes):
    """Put settings in force: a whole :class:`~shbake.settings.Settings`, or changes.

    Parameters
    ----------
    settings : shbake.Settings, optional
        Settings to apply as they are.
    **changes
        ``variant``, ``threads``, ``max_pixels``: fields of the current settings to change
        (None leaves one as it is).

    Returns
    -------
    shbake.Settings
        The settings now in force.

    Raises
    ------
    shbake.UsageError
        A bad value.
    BackendError
        Another variant after the first kernel has run.
    """
    new = settings if settings is not None else dataclasses.replace(
        st.current(), **{k: v for k, v in changes.items() if v is not None})
    if not isinstance(new, st.Settings):
        raise UsageError(f"configure(): settings must be a shbake.Settings, got "
                         f"{type(new).__name__}")
    _apply(new)
    st.put(new)
    return new


def _apply(settings) -> None:
    """The backend's part of :func:`configure`: the variant and the thread count."""
    global _variant
    with LOCK:
        want = None if settings.variant == "auto" else settings.variant
        if _arrays is None:
            _variant = want  # None: "auto", resolved on first use
            return
        if want is not None and want != _variant:
            raise BackendError(f"set_variant(): shbake already runs on {_variant}; choose "
                               f"{want} before the first bake")
        if settings.threads:
            import drjit as dr

            dr.set_thread_count(settings.threads)


def set_variant(name: str) -> None:
    """Choose the variant before the first bake.

    Parameters
    ----------
    name : {"auto", "llvm_ad_rgb", "cuda_ad_rgb"}
        The variant; "auto" is CUDA where Dr.Jit finds a GPU, else LLVM.

    Raises
    ------
    shbake.UsageError
        An unknown name.
    BackendError
        Another variant after the first kernel has run.
    """
    configure(variant=name)


HINT = ("install libLLVM 19 (Debian/Ubuntu: apt-get install libllvm19; Dr.Jit finds it by "
        "itself) or point DRJIT_LIBLLVM_PATH at a libLLVM-19.so (or newer)")


def _named_llvm_major(path: str) -> int | None:
    """The major version in a libLLVM file name (libLLVM-14.so.1, libLLVM.so.15, ...), if any."""
    m = re.search(r"libLLVM[-.](?:so\.)?(\d+)", os.path.basename(path))
    return int(m.group(1)) if m else None


def _check_llvm_name():
    where = os.environ.get("DRJIT_LIBLLVM_PATH")
    named = _named_llvm_major(where) if where else None
    if named is not None and named < 15:
        raise BackendError(f"DRJIT_LIBLLVM_PATH={where} is libLLVM {named}, which Dr.Jit 1.5 "
                           f"cannot use (it needs 15 or newer, and 15-16 abort): {HINT}")
    return where


def check_llvm() -> tuple:
    """Raise :class:`BackendError` unless Dr.Jit's LLVM backend has a libLLVM that works.

    A DRJIT_LIBLLVM_PATH whose file name says LLVM < 15 is refused before Dr.Jit loads it:
    Dr.Jit cannot use it anyway, and a process whose Dr.Jit had rejected such a library was seen
    to hang at exit here (intermittently, in the test suite)."""
    where = _check_llvm_name()
    import drjit as dr

    ver = tuple(dr.detail.llvm_version())
    hint = HINT
    if ver[0] < 0:
        src = f"DRJIT_LIBLLVM_PATH={where}" if where else "the system library path"
        raise BackendError(f"Dr.Jit could not load libLLVM from {src} (missing, or older than "
                           f"15): {hint}")
    if ver[0] < MIN_LLVM_MAJOR:
        raise BackendError(
            f"Dr.Jit found libLLVM {'.'.join(map(str, ver))}, which makes Dr.Jit 1.5 abort the "
            f"process (LLVM 14-16 cannot select 'fmaximum'); {hint}")
    return ver


def arrays() -> SimpleNamespace:
    """The Dr.Jit array types of the chosen variant's backend, after the backend checks."""
    global _arrays
    if _arrays is not None:
        return _arrays
    with LOCK:
        if _arrays is None:
            name = variant()
            if name.startswith("llvm"):
                check_llvm()  # before anything imports drjit: importing it starts the backend
                import drjit.llvm.ad as mod
            else:
                import drjit as dr

                if not dr.has_backend(dr.JitBackend.CUDA):
                    raise BackendError(f"variant {name} needs a CUDA GPU and driver, and Dr.Jit "
                                       f"found none; use llvm_ad_rgb")
                import drjit.cuda.ad as mod
            if st.current().threads:
                import drjit as dr

                dr.set_thread_count(st.current().threads)
            _arrays = SimpleNamespace(Float=mod.Float, Float64=mod.Float64, UInt32=mod.UInt32,
                                      Int32=mod.Int32, Bool=mod.Bool, Array3f=mod.Array3f,
                                      TensorXf=mod.TensorXf, module=mod)
    return _arrays


@contextlib.contextmanager
def start_while_decoding():
    """Inside this block, the first :func:`decoding` of the process starts the backend.

    ``bake()`` reads its file in this block: a new process (``shbake bake FILE``) then loads
    Dr.Jit (its extension and libLLVM, ~0.2 s) while OpenEXR decodes the pixels, which it does
    without the GIL, instead of after it.
    """
    old = getattr(_overlap, "on", False)
    _overlap.on = True
    try:
        yield
    finally:
        _overlap.on = old


def decoding() -> None:
    """A decoder is about to spend a while in C without the GIL: within
    :func:`start_while_decoding`, start :func:`arrays` in another thread (once per process).

    Called right before the pixels are decoded, not earlier: the extension loads holding the
    GIL, so Python work of this thread in between would only wait for it.  An error is left
    for the caller's own :func:`arrays` call to raise (it runs the same checks again)."""
    global _loader
    if not getattr(_overlap, "on", False) or _arrays is not None or _loader is not None:
        return

    def load():
        try:
            arrays()
        except BaseException:  # noqa: BLE001 - raised again where the backend is needed
            pass

    _loader = threading.Thread(target=load, name="shbake-backend-start")
    _loader.start()


def mitsuba():
    """Import Mitsuba with shbake's variant set (after the libLLVM check)."""
    arrays()
    import mitsuba as mi

    if mi.variant() != variant():
        mi.set_variant(variant())
    return mi

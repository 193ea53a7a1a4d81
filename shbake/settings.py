"""Explicit settings: the Dr.Jit variant, the thread count and the pixel limit.

One :class:`Settings` value is in force per process (:func:`current`).  It starts from the
environment (``SHBAKE_VARIANT``, ``SHBAKE_THREADS``, ``SHBAKE_MAX_PIXELS``) and is changed with
:func:`shbake.configure` (:func:`shbake.backend.configure`; the command line's ``--variant``,
``--threads``, ``--max-pixels``).  Batch
and grid workers never read the environment for these: the parent passes its settings to every
local worker process and Dask task (:mod:`shbake.parallel`), which apply them before baking, so
``--variant`` reaches them; every JSON records the variant that baked it (``source.variant``).
"""

from __future__ import annotations

import dataclasses
import os

from .errors import UsageError

#: Largest map read by default (16384×8192).
DEFAULT_MAX_PIXELS = 1 << 27
#: The variants shbake runs on; "auto" picks CUDA where Dr.Jit finds a GPU.
VARIANTS = ("auto", "llvm_ad_rgb", "cuda_ad_rgb")


@dataclasses.dataclass(frozen=True)
class Settings:
    """Process settings, passed explicitly to every worker (module docstring).

    Parameters
    ----------
    variant : {"auto", "llvm_ad_rgb", "cuda_ad_rgb"}
        The Dr.Jit/Mitsuba variant; "auto" is CUDA where Dr.Jit finds a GPU, else LLVM.
    threads : int, optional
        Decode and kernel threads (None: all cores).
    max_pixels : int
        The largest map read (default 2^27); six cube faces count together.

    Raises
    ------
    UsageError
        A value out of range.
    """

    variant: str = "auto"
    threads: int | None = None
    max_pixels: int = DEFAULT_MAX_PIXELS

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise UsageError(f"variant must be one of {', '.join(VARIANTS)}, got {self.variant!r}")
        if self.threads is not None and (isinstance(self.threads, bool) or
                                         not isinstance(self.threads, int) or self.threads < 1):
            raise UsageError(f"threads must be a positive integer, got {self.threads!r}")
        if isinstance(self.max_pixels, bool) or not isinstance(self.max_pixels, int) \
                or self.max_pixels < 1:
            raise UsageError(f"max_pixels must be a positive integer, got {self.max_pixels!r}")


def _int_env(name: str):
    text = os.environ.get(name)
    if not text:
        return None
    try:
        return int(text)
    except ValueError:
        raise UsageError(f"{name} must be an integer, got {text!r}") from None


def from_environment() -> Settings:
    """Settings from ``SHBAKE_VARIANT``, ``SHBAKE_THREADS`` and ``SHBAKE_MAX_PIXELS``."""
    mp = _int_env("SHBAKE_MAX_PIXELS")
    return Settings(variant=os.environ.get("SHBAKE_VARIANT") or "auto",
                    threads=_int_env("SHBAKE_THREADS"),
                    max_pixels=DEFAULT_MAX_PIXELS if mp is None else mp)


_current: Settings | None = None


def current() -> Settings:
    """The settings in force (read from the environment the first time)."""
    global _current
    if _current is None:
        _current = from_environment()
    return _current


def put(settings: Settings) -> None:
    """Record ``settings`` as the ones in force (:func:`shbake.backend.configure` calls this
    after the backend accepted them)."""
    global _current
    _current = settings


def max_pixels() -> int:
    """The pixel limit in force."""
    return current().max_pixels


def check_pixels(count: int, what: str, limit: int | None = None, unit: str = "pixels") -> None:
    """Refuse an allocation of ``count`` pixels (texels, probe coefficients) over the limit in
    force, before anything is allocated.  One home for every size option's limit: ``what``
    names the option and its value (``--size 20000``) and what it would allocate.

    Raises
    ------
    UsageError
        ``count`` over the limit; the message says how to raise it.
    """
    limit = max_pixels() if limit is None else int(limit)
    if count > limit:
        size = f" (~{count * 12 / 2**30:.3g} GiB as float32 RGB)" if unit == "pixels" else ""
        raise UsageError(f"{what} = {count:,} {unit}{size} is over the limit of {limit:,} (raise "
                         f"max_pixels= or SHBAKE_MAX_PIXELS)")

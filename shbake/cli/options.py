"""The command line's vocabulary: each option's parser and choice list, from the library.

Every parser turns one option's text into a value with the library's own validator and raises
:class:`~shbake.errors.UsageError` with a message that echoes the text and the allowed range;
the command line (:mod:`shbake.cli`) only hands these to argparse.  Choice lists come from the
registries (layouts, export targets, frames, windows, metrics, variants, mirror axes).
"""

from __future__ import annotations

import math

from ..errors import UsageError

#: Options whose values are comma-separated vectors that may start with '-'.
VECTOR_OPTIONS = ("--at", "--bbox", "--axis", "--matrix", "--euler-zyz", "--res")
#: The largest ``--seed``: Mitsuba's sampler seeds are 32-bit unsigned integers.
SEED_MAX = (1 << 32) - 1


def read_formats() -> str:
    """The image formats read, for help texts: "EXR, HDR, PNG, ..." (the registry's order)."""
    from ..images import FORMATS

    return ", ".join(name.upper() for name, (_, _, magics) in FORMATS.items() if magics)


def layouts() -> tuple:
    """``--layout``/``--to`` of convert: the layout registry's names."""
    from .. import layouts as registry

    return registry.names()


def layout_help() -> str:
    from .. import layouts as registry

    return registry.help_text()


def targets() -> tuple:
    """``export --to``: the export registry's names."""
    from ..export import TARGETS

    return tuple(TARGETS)


def volumes() -> tuple:
    """``grid --to``: the probe-volume registry's names."""
    from ..volumes import VOLUMES

    return tuple(VOLUMES)


def export_targets() -> tuple:
    """``export --to``: the export targets, then the volume targets of no other name."""
    return targets() + tuple(v for v in volumes() if v not in targets())


def image_help() -> str:
    """The image formats an output may be, from :data:`shbake.images.FORMATS`."""
    from ..images import FORMATS, writes, writes_lighting

    return ", ".join(f"{'/'.join(exts)} {name}"
                     + ("" if writes_lighting(name) else " (8-bit preview)")
                     for name, (_, exts, _) in FORMATS.items() if writes(name))


def frames() -> tuple:
    """``--frame``: the named frames."""
    from ..frames import FRAMES

    return tuple(FRAMES)


def mirror_axes() -> tuple:
    from ..frames import MIRROR_AXES

    return MIRROR_AXES


def nan_policies() -> tuple:
    from ..baking import NAN_POLICIES

    return NAN_POLICIES


def metrics() -> tuple:
    from ..imagediff import METRICS

    return METRICS


def variants() -> tuple:
    from ..settings import VARIANTS

    return VARIANTS


def window_help() -> str:
    from ..windows import help_text

    return help_text()


def l_max_upto(most: int | None = None):
    """A parser of ``--lmax``: an integer in [0, ``most``] (default L_MAX_LIMIT), for a command
    whose own limit is ``most``."""
    def parse(text: str) -> int:
        from ..conventions import L_MAX_LIMIT

        top = L_MAX_LIMIT if most is None else most
        try:
            value = int(text)
        except ValueError:
            raise UsageError(f"--lmax must be an integer in [0, {top}], got {text!r}") from None
        if not 0 <= value <= top:
            raise UsageError(f"--lmax must be in [0, {top}], got {value}")
        return value
    return parse


#: ``--lmax``: an integer in [0, L_MAX_LIMIT].
l_max = l_max_upto()


def non_negative(name: str, most: float = 1e12):
    """A parser of a finite number in [0, ``most``] for option ``name``."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not (0 <= value <= most):
            raise UsageError(f"{name} must be a number in [0, {most:g}], got {text!r}")
        return value
    return parse


def positive(name: str):
    """A parser of a positive finite number for option ``name``."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not (value > 0 and math.isfinite(value)):
            raise UsageError(f"{name} must be a positive finite number, got {text!r}")
        return value
    return parse


def count(name: str, low: int = 1):
    """A parser of an integer >= ``low`` for option ``name``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise UsageError(f"{name} must be an integer >= {low}, got {text!r}") from None
        if value < low:
            raise UsageError(f"{name} must be an integer >= {low}, got {value}")
        return value
    return parse


def threads(text: str) -> int:
    """``--threads``: an integer in [1, :func:`shbake.settings.max_threads`] (this machine's
    cores times :data:`shbake.settings.THREADS_PER_CORE`)."""
    from ..settings import check

    try:
        value = int(text)
    except ValueError:
        value = text
    return check("threads", value, "--threads", text)


def max_threads_help() -> str:
    from ..settings import THREADS_PER_CORE, max_threads

    return f"{max_threads()} ({THREADS_PER_CORE} per core)"


def seed(text: str) -> int:
    """``--seed``: an integer in [0, :data:`SEED_MAX`]."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= SEED_MAX:
        raise UsageError(f"--seed must be an integer in [0, {SEED_MAX}] (Mitsuba's sampler "
                         f"seeds are 32-bit), got {text!r}")
    return value


def integers(n: int, name: str, low: int = 1):
    """A parser of ``n`` comma-separated integers >= ``low`` for option ``name``."""
    def parse(text: str) -> list:
        try:
            vals = [int(v) for v in text.split(",")]
        except ValueError:
            vals = []
        if len(vals) != n or min(vals) < low:
            raise UsageError(f"{name} must be {n} comma-separated integers >= {low}, got {text!r}")
        return vals
    return parse


def convert_size(text: str):
    """``convert --size``: one number N, or the image's WxH (:func:`shbake.layouts.core.size_of`
    turns it into N for the target layout)."""
    if "x" in text.lower():
        try:
            w, h = (int(v) for v in text.lower().split("x"))
        except ValueError:
            raise UsageError(f"--size must be N or WIDTHxHEIGHT, got {text!r}") from None
        if w < 1 or h < 1:
            raise UsageError(f"--size must be at least 1x1, got {text!r}")
        return w, h
    return count("--size")(text)


def image_size(text: str) -> tuple:
    """``--size WxH`` of an irradiance map: at least 1x3 (its upper limit is the pixel limit in
    force, :func:`shbake.settings.check_pixels`, checked before the bake)."""
    from ..conventions import MIN_ROWS

    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size must be WIDTHxHEIGHT, e.g. 256x128, got {text!r}") from None
    if w < 1 or h < MIN_ROWS:
        raise UsageError(f"--size must be at least 1x{MIN_ROWS}, got {text!r}")
    return w, h


def floats(n: int, name: str):
    """A parser of ``n`` comma-separated finite numbers for option ``name``."""
    def parse(text: str) -> list:
        try:
            vals = [float(v) for v in text.split(",")]
        except ValueError:
            vals = []
        if len(vals) != n or not all(map(math.isfinite, vals)):
            raise UsageError(f"{name} must be {n} comma-separated numbers, got {text!r}")
        return vals
    return parse


def lights(text: str):
    """``--lights``: a count 0..8 or ``auto`` (:func:`shbake.lights.parse_count`)."""
    from ..lights import parse_count

    return parse_count(text, "--lights")


def lights_help() -> str:
    from ..lights import CHOICES

    return CHOICES


def window(text: str) -> str:
    """``--window``: a registered window (validated by :func:`shbake.windows.parse`)."""
    from ..windows import parse

    parse(text)
    return text


def rotation(axis=None, angle=None, euler_zyz=None, matrix=None, required: bool = False):
    """The 3×3 rotation that ``--axis/--angle``, ``--euler-zyz`` or ``--matrix`` give, or None.

    Raises
    ------
    UsageError
        Two ways given, --axis without --angle, none when ``required``, or a bad rotation.
    """
    given = [n for n, v in (("--axis", axis), ("--euler-zyz", euler_zyz), ("--matrix", matrix))
             if v is not None]
    if len(given) > 1:
        raise UsageError("give one of --axis/--angle, --euler-zyz, --matrix")
    if (axis is None) != (angle is None):
        raise UsageError("--axis and --angle go together")
    if not given:
        if required:
            raise UsageError("give a rotation: --axis X,Y,Z --angle DEG, --euler-zyz A,B,G or "
                             "--matrix R00,...,R22")
        return None
    from .. import frames

    try:  # the library names its function; the user typed options
        if axis is not None:
            return frames.axis_angle(axis, angle)
        if euler_zyz is not None:
            return frames.euler_zyz_to_matrix(*euler_zyz)
    except UsageError as e:
        what = "--axis/--angle" if axis is not None else "--euler-zyz"
        raise UsageError(f"{what}: {str(e).split('(): ', 1)[-1]}") from None
    import numpy as np

    return frames.check_rotation(np.array(matrix).reshape(3, 3), "--matrix")


def tolerance(text: str) -> float:
    """``diff --tol``: a finite number (``shbake diff`` refuses a negative one for the error
    metrics, whose values are never negative)."""
    import math

    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"--tol must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise UsageError(f"--tol must be finite, got {text!r}")
    return value


def noise(text: str) -> float:
    """``diff --noise``: a relative RMS noise, a finite number >= 0
    (:func:`shbake.imagediff.check_noise`)."""
    from ..imagediff import check_noise

    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"--noise must be a number, got {text!r}") from None
    try:
        return check_noise(value)
    except UsageError:
        raise UsageError(f"--noise must be a finite number >= 0, got {text!r}") from None


def join_negative_values(argv: list) -> list:
    """``--at -0.4,0,1`` → ``--at=-0.4,0,1``: argparse would take '-0.4,0,1' for an option."""
    out, k = [], 0
    while k < len(argv):
        a = argv[k]
        if a in VECTOR_OPTIONS and k + 1 < len(argv) and argv[k + 1][:1] == "-" \
                and (argv[k + 1][1:2].isdigit() or argv[k + 1][1:2] == "."):
            out.append(f"{a}={argv[k + 1]}")
            k += 2
            continue
        out.append(a)
        k += 1
    return out

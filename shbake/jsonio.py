"""Coefficient files: the ``shbake.sh/1`` JSON schema, written and read.

Schema (every key is written; readers need the first eight)::

    {
      "format": "shbake.sh/1",
      "l_max": 2,
      "basis": "real-orthonormal-condon-shortley",
      "order": "l(l+1)+m",
      "frame": "mitsuba-world-y-up",
      "radiance":   [[r, g, b], ...],      # (l_max+1)² triples, L_lm = ∫ L Y_lm dω
      "irradiance": [[r, g, b], ...],      # E_lm = Â_l L_lm;  E(n) = Σ E_lm Y_lm(n)
      "std_error":  [[r, g, b], ...],      # probes only: standard error of each radiance coeff.
      "lights": [{"direction": [x, y, z], "irradiance": [r, g, b], "solid_angle": sr,
                  "texels": n, "radius_deg": deg}, ...],   # bake --sun/--lights only
      "source": {...},                     # input file or array, its size, conversions
      "units": {...},                      # what the two quantities are
      "shbake_version": "x.y.z"
    }

Numbers are written with Python's shortest round-trip repr, so equal inputs give equal bytes.
"""

from __future__ import annotations

import json
import math
import os
import types

import numpy as np

from ._version import __version__
from . import conventions as cv
from .atomic import write_text
from .errors import InputError, UsageError
from .images import FORMATS
from .lights import MAX_LIGHTS, Light
from .provenance import Diagnostics, Source
from .result import SH

UNITS = {
    "radiance": "the map's pixel values (radiance); coefficients L_lm = integral of L Y_lm",
    "irradiance": "E(n) = integral of L(w) max(0, n.w) dw; diffuse outgoing radiance = albedo * E / pi",
}
#: Added to ``units`` when the file has lights.
LIGHT_UNITS = ("directional lights taken out of the map: direction (unit, the coefficients' "
               "frame) towards the light; irradiance = E_perp, the irradiance at normal "
               "incidence (integral of the removed radiance over its solid angle, RGB); "
               "E(n) = SH term + sum of E_perp max(0, n.direction)")


def to_dict(sh: SH) -> dict:
    """The JSON-ready dict of a result (schema in the module docstring): every value is a plain
    Python number, string, list or dict, and a non-finite number is None (:func:`jsonable`)."""
    return {
        "format": cv.FORMAT,
        "l_max": sh.l_max,
        "basis": sh.basis,
        "order": sh.order,
        "frame": sh.frame,
        "radiance": _rows(sh.radiance),
        "irradiance": _rows(sh.irradiance),
        **({"std_error": _rows(sh.std_error)} if sh.std_error is not None else {}),
        **({"lights": [jsonable(light.to_dict()) for light in sh.lights]} if sh.lights else {}),
        **({"diagnostics": sh.diagnostics.to_dict()} if sh.diagnostics is not None else {}),
        "source": sh.source.to_dict(),
        "units": dict(UNITS, **({"lights": LIGHT_UNITS} if sh.lights else {})),
        "shbake_version": __version__,
    }


def _rows(a) -> list:
    """Coefficient rows as lists of Python floats, non-finite values as None (:func:`jsonable`
    of an array, without its per-value type dispatch)."""
    return [[v if math.isfinite(v) else None for v in row] for row in np.asarray(a, np.float64).tolist()]


def jsonable(obj):
    """JSON-ready data: numpy scalars as Python numbers, and non-finite floats as null (strict
    JSON has no NaN or Infinity; the writer of a figure says why it is null)."""
    if isinstance(obj, (dict, types.MappingProxyType)):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def strict_dumps(obj, **kw) -> str:
    """``json.dumps`` of :func:`jsonable` data that refuses NaN/Infinity: every JSON file shbake
    writes is strict JSON."""
    return json.dumps(jsonable(obj), allow_nan=False, **kw)


def dumps(sh: SH) -> str:
    """The text of :func:`write_json` (strict JSON; :func:`to_dict` is JSON-ready already, so it
    is not passed through :func:`jsonable` a second time)."""
    return json.dumps(to_dict(sh), allow_nan=False, indent=1) + "\n"


def write_json(sh: SH, path) -> None:
    """Write the JSON file (schema in the module docstring) atomically.

    Parameters
    ----------
    sh : SH or shbake.Probe
        The coefficients (a probe's are its ``sh``).
    path : str or os.PathLike
        The output file.

    Raises
    ------
    UsageError
        ``sh`` is neither coefficients nor a probe.
    OutputError
        The file cannot be written (nothing is left behind).
    """
    write_text(path, dumps(_coefficients(sh, "write_json()")))


def _coefficients(sh, where: str) -> SH:
    """``sh``, or a probe's coefficients (``probe.sh``); UsageError for anything else."""
    inner = getattr(sh, "sh", None)
    if not isinstance(sh, SH) and isinstance(inner, SH):
        return inner
    if not isinstance(sh, SH):
        raise UsageError(f"{where}: sh must be coefficients (shbake.SH) or a probe, got "
                         f"{type(sh).__name__}")
    return sh


def from_dict(data, where: str = "coefficients") -> SH:
    """Validate a ``shbake.sh/1`` dict and build the result; InputError names what is wrong."""
    if not isinstance(data, dict):
        raise InputError(f"{where}: expected a JSON object, got {type(data).__name__}")
    if data.get("format") != cv.FORMAT:
        raise InputError(f"{where}: 'format' must be {cv.FORMAT!r}, got {data.get('format')!r}")
    for key, want in (("basis", cv.BASIS), ("order", cv.ORDER), ("frame", cv.FRAME)):
        if data.get(key) != want:
            raise InputError(f"{where}: {key!r} must be {want!r}, got {data.get(key)!r}")
    l_max = data.get("l_max")
    try:
        cv.check_l_max(l_max, where)
    except (TypeError, ValueError) as e:
        raise InputError(str(e)) from None
    n = cv.n_coeffs(l_max)
    rad = _numbers(data.get("radiance"), (n, 3), where, "radiance", f" for l_max {l_max}")
    se = data.get("std_error")
    if se is not None:
        se = _numbers(se, rad.shape, where, "std_error")
        if (se < 0).any():
            raise InputError(f"{where}: 'std_error' has negative values")
    _check_depth(data, where)
    source = Source.from_dict(data.get("source", {}), where, "source")
    diag = data.get("diagnostics")
    diag = None if diag is None else Diagnostics.from_dict(diag, where, "diagnostics")
    lights = _lights(data.get("lights", []), where)
    return SH(radiance=rad, source=source, std_error=se, diagnostics=diag, lights=lights)


def _lights(value, where: str) -> tuple:
    """The ``lights`` list: each an object with a unit direction and a finite irradiance >= 0."""
    if not isinstance(value, list) or len(value) > MAX_LIGHTS:
        raise InputError(f"{where}: 'lights' must be a list of at most {MAX_LIGHTS} objects, got "
                         f"{_kind(value) if not isinstance(value, list) else f'{len(value)} items'}")
    out = []
    for k, item in enumerate(value):
        field = f"lights[{k}]"
        if not isinstance(item, dict):
            raise InputError(f"{where}: {field!r} must be an object, got {_kind(item)}")
        d = _numbers(item.get("direction"), (3,), where, f"{field}.direction")
        if abs(np.linalg.norm(d) - 1) > 1e-6:
            raise InputError(f"{where}: '{field}.direction' must be a unit vector, got length "
                             f"{np.linalg.norm(d):.6g}")
        e = _numbers(item.get("irradiance"), (3,), where, f"{field}.irradiance")
        if (e < 0).any():
            raise InputError(f"{where}: '{field}.irradiance' must be >= 0")
        extra = {}
        for key, kind in (("solid_angle", float), ("texels", int), ("radius_deg", float)):
            v = item.get(key, 0)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 \
                    or (kind is int and not isinstance(v, int)):
                raise InputError(f"{where}: '{field}.{key}' must be a number >= 0"
                                 + (" (an integer)" if kind is int else ""))
            extra[key] = v
        norm = float(np.linalg.norm(d))
        out.append(Light(direction=d if abs(norm - 1) < 1e-12 else d / norm, irradiance=e,
                         solid_angle=float(extra["solid_angle"]), texels=int(extra["texels"]),
                         radius_deg=float(extra["radius_deg"])))
    return tuple(out)


#: Deepest nesting accepted in a coefficient file (shbake writes depth 4).
MAX_DEPTH = 32


def _kind(v) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean",
            type(None): "null"}.get(type(v), "a number")


def _numbers(value, shape: tuple, where: str, field: str, note: str = "") -> np.ndarray:
    """``value`` as finite float64 numbers of ``shape``; InputError naming the field."""
    what = f"{where}: {field!r} must be " + ("a list of [r, g, b] numbers" if shape[-1:] == (3,)
                                           and len(shape) == 2 else f"numbers of shape {shape}")
    if _has_non_number(value):
        raise InputError(what)
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(what) from None
    if a.shape != shape:
        raise InputError(f"{where}: {field!r} must have shape {shape}{note}, got {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(f"{where}: {field!r} has non-finite values")
    return a


def _has_non_number(value) -> bool:
    """A string, object, boolean or null anywhere in ``value`` (numpy would take true as 1)."""
    stack = [value]
    while stack:
        v = stack.pop()
        if isinstance(v, list):
            stack.extend(v)
        elif isinstance(v, bool) or not isinstance(v, (int, float)):
            return True
    return False


def _check_depth(data, where: str) -> None:
    """Refuse nesting deeper than MAX_DEPTH (iteratively: no recursion to exhaust)."""
    stack = [(data, 1)]
    while stack:
        obj, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise InputError(f"{where}: JSON nested deeper than {MAX_DEPTH} levels")
        items = obj.values() if isinstance(obj, dict) else obj if isinstance(obj, list) else ()
        stack.extend((v, depth + 1) for v in items if isinstance(v, (dict, list)))


def _refuse_images(path: str) -> None:
    """An image given where coefficients are expected: say to bake it first."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(16)
    except OSError:
        return  # the JSON reader says what is wrong
    if any(head.startswith(m) for _, _, magics in FORMATS.values() for m in magics):
        stem = os.path.splitext(os.path.basename(path))[0]
        raise InputError(f"{path}: is an image, not coefficients: bake it first (shbake bake "
                         f"{path} -o {stem}.json)")


def read_json(path) -> SH:
    """Read a coefficient file (``shbake.sh/1``, as :func:`write_json` writes it).

    Parameters
    ----------
    path : str or os.PathLike
        The JSON file.

    Returns
    -------
    SH
        The coefficients with their conventions, source and diagnostics.

    Raises
    ------
    InputError
        A missing file, invalid JSON, or a field that is missing or malformed (named).
    """
    path = os.fspath(path)
    _refuse_images(path)
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, not a JSON file") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{path}: not valid JSON ({e})") from None
    except RecursionError:
        raise InputError(f"{path}: JSON nested too deep to read (shbake reads at most "
                         f"{MAX_DEPTH} levels)") from None
    return from_dict(data, path)

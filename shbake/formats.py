"""Coefficient files: the ``shbake.sh/1`` JSON schema, and the plain-text table.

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
      "source": {...},                     # input file or array, its size, conversions
      "units": {...},                      # what the two quantities are
      "shbake_version": "x.y.z"
    }

Numbers are written with Python's shortest round-trip repr, so equal inputs give equal bytes.
"""

from __future__ import annotations

import json
import os

import numpy as np

from . import __version__
from . import conventions as cv
from .atomic import write_text
from .errors import InputError
from .result import SH

UNITS = {
    "radiance": "the map's pixel values (radiance); coefficients L_lm = integral of L Y_lm",
    "irradiance": "E(n) = integral of L(w) max(0, n.w) dw; diffuse outgoing radiance = albedo * E / pi",
}


def to_dict(sh: SH) -> dict:
    """The JSON-ready dict of a result (schema in the module docstring)."""
    return {
        "format": cv.FORMAT,
        "l_max": sh.l_max,
        "basis": sh.basis,
        "order": sh.order,
        "frame": sh.frame,
        "radiance": [[float(v) for v in row] for row in sh.radiance],
        "irradiance": [[float(v) for v in row] for row in sh.irradiance],
        **({"std_error": [[float(v) for v in row] for row in sh.std_error]}
           if sh.std_error is not None else {}),
        **({"diagnostics": _jsonable(dict(sh.diagnostics))} if sh.diagnostics is not None else {}),
        "source": _jsonable(dict(sh.source)),
        "units": UNITS,
        "shbake_version": __version__,
    }


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def dumps(sh: SH) -> str:
    return json.dumps(to_dict(sh), indent=1) + "\n"


def write_json(sh: SH, path) -> None:
    """Write the JSON file atomically."""
    write_text(path, dumps(sh))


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
    try:
        rad = np.array(data.get("radiance"), dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: 'radiance' must be a list of [r, g, b] numbers") from None
    n = cv.n_coeffs(l_max)
    if rad.shape != (n, 3):
        raise InputError(f"{where}: 'radiance' must have shape ({n}, 3) for l_max {l_max}, "
                         f"got {rad.shape}")
    if not np.isfinite(rad).all():
        raise InputError(f"{where}: 'radiance' has non-finite values")
    se = data.get("std_error")
    if se is not None:
        try:
            se = np.array(se, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{where}: 'std_error' must be a list of [r, g, b] numbers") from None
        if se.shape != rad.shape:
            raise InputError(f"{where}: 'std_error' must have shape {rad.shape}, got {se.shape}")
    diag = data.get("diagnostics")
    if diag is not None and not isinstance(diag, dict):
        raise InputError(f"{where}: 'diagnostics' must be an object")
    return SH(radiance=rad, source=data.get("source") or {}, std_error=se, diagnostics=diag)


def read_json(path) -> SH:
    """Read a coefficient file written by :func:`write_json`."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, not a JSON file") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{path}: not valid JSON ({e})") from None
    return from_dict(data, path)


def table(sh: SH, quantity: str = cv.IRRADIANCE) -> str:
    """A readable table of one quantity's coefficients."""
    coeffs = sh.irradiance if quantity == cv.IRRADIANCE else sh.radiance
    src = dict(sh.source)
    what = src.get("path") or src.get("name") or src.get("array") or (
        f"probe at {tuple(src['position'])} in {src.get('scene')}" if "position" in src else "lighting")
    lines = [f"{what}: l_max {sh.l_max}, {cv.n_coeffs(sh.l_max)} coefficients, frame {sh.frame}, "
             f"basis {sh.basis}, order k = {sh.order}",
             f"{quantity} coefficients" + (" E_lm = A_l L_lm (E(n) = sum E_lm Y_lm(n))"
                                            if quantity == cv.IRRADIANCE else " L_lm"),
             f"{'k':>4} {'l':>3} {'m':>4} {'R':>14} {'G':>14} {'B':>14}"]
    for k, row in enumerate(coeffs):
        l, m = cv.sh_lm(k)
        lines.append(f"{k:>4} {l:>3} {m:>4} " + " ".join(f"{v:>14.6g}" for v in row))
    return "\n".join(lines) + "\n"

"""Exports of 9-coefficient irradiance to engines, each in the target's own convention.

The package face: every public name of :mod:`shbake.export.core` (the conventions, the
registry and the writers), importable from here as it was from the old ``shbake/export.py``.
"""

from __future__ import annotations

from .core import (A, CS_SIGN, DEFAULT_FRAME, NAMES, TARGETS, Placement, Target,
                   TruncationWarning, babylon_polynomial, export, frame_matrix, nine, placement,
                   prescaled, source_model, table, target, write)

"""Scene probes: SH of the radiance Mitsuba renders at points inside a scene, and probe grids.

* :mod:`~shbake.probes.capture`: rays from a point into a lat-long capture, its SH (the exact
  projection of :mod:`shbake.project`), error bars from independent batches, the inside test.
* :mod:`~shbake.probes.distribute`: the capture's chunks of rays, traced here or on a Dask
  cluster (settings by :mod:`shbake.parallel`), identical either way.
* :mod:`~shbake.probes.probe`: one probe (:class:`Probe`, :func:`bake_probe`).
* :mod:`~shbake.probes.grid`: probes on a regular grid and E between them (:class:`ProbeGrid`,
  :func:`bake_grid`, :func:`grid_positions`).
* :mod:`~shbake.probes.gridio`: grid files (:data:`GRID_FORMAT`, :func:`save_grid`,
  :func:`load_grid`).

Mitsuba's own irradiance estimate, the probes' independent reference, is
:func:`shbake.render.measure_irradiance`.
"""

from __future__ import annotations

from .capture import CAPTURE_HEIGHT, backface_fractions
from .grid import ProbeGrid, bake_grid, grid_positions
from .gridio import GRID_FORMAT, load_grid, save_grid
from .probe import Probe, ProbeGeometryWarning, bake_probe

__all__ = ["CAPTURE_HEIGHT", "GRID_FORMAT", "Probe", "ProbeGeometryWarning", "ProbeGrid",
           "backface_fractions", "bake_grid", "bake_probe", "grid_positions", "load_grid",
           "save_grid"]

"""What a bake's input files are: one map, or a batch of maps.

* One map of a layout takes :func:`files_per_map` files (six for ``faces``, else one);
  :func:`map_source` checks the count and gives what :func:`shbake.bake` and
  :func:`shbake.convert` read (a path, or the list of the layout's files).
* :func:`plan` decides for a bake: several files that are not one map's, or worker processes
  or a cluster asked for, make a batch (:func:`shbake.batch.bake_many`, one JSON each in a
  folder); no file is the default sky.  What goes only with one map (an irradiance map, a
  rotation) or only with several (workers) is refused by name.

This module imports neither the batch machinery nor a backend: a bake of one map pays for
neither.
"""

from __future__ import annotations

import dataclasses
import os

from . import layouts
from .errors import UsageError


def files_per_map(layout: str = "auto") -> int:
    """How many files one map of ``layout`` takes (the registry's ``files``; ``auto``: one).

    Raises
    ------
    UsageError
        An unknown layout name.
    """
    return 1 if layout == "auto" else layouts.get(layout).files


def map_source(inputs, layout: str = "auto", what: str = "a map"):
    """The source of one map of ``layout`` from its files: the one path, or the list of the
    layout's files (faces: px nx py ny pz nz).

    Parameters
    ----------
    inputs : list
        The input paths.
    layout : str
        "auto" or a registered layout name.
    what : str
        Who takes them, for the message of a wrong count (``"convert"``).

    Raises
    ------
    UsageError
        Not as many files as one map of ``layout`` takes, or an unknown layout.
    """
    inputs = [os.fspath(p) for p in inputs]
    files = files_per_map(layout)
    if len(inputs) == files:
        return inputs if files > 1 else inputs[0]
    if files > 1:
        raise UsageError(f"layout={layout} takes {files} inputs (+X -X +Y -Y +Z -Z), got "
                         f"{len(inputs)}")
    raise UsageError(f"{what} takes 1 input for layout={layout}, got {len(inputs)} (six with "
                     f"layout=faces)")


@dataclasses.dataclass(frozen=True)
class Plan:
    """What a bake of some input files is (:func:`plan`).

    ``batch`` False: one map, ``source`` is what :func:`shbake.bake` reads (None: the default
    sky; a path; the list of a layout's files).  ``batch`` True: several maps, ``source`` the
    tuple of their paths for :func:`shbake.batch.bake_many`.
    """

    batch: bool
    source: object


def _one_map(source, skip_unchanged, summary) -> Plan:
    """The plan of one map; what is for a batch only is refused."""
    if skip_unchanged or summary:
        raise UsageError("skip_unchanged=True and summary= are for a batch (several inputs into "
                         "an output folder)")
    return Plan(batch=False, source=source)


def plan(inputs, layout: str = "auto", jobs: int = 1, scheduler=None, output=None,
         irradiance_map=None, rotation=None, skip_unchanged: bool = False,
         summary=None) -> Plan:
    """Whether ``inputs`` are one map or a batch, and what to bake, before any file is read.

    Parameters
    ----------
    inputs : list
        The input paths (none: the default sky).
    layout : str
        "auto" or a registered layout name; a layout of several files (faces) takes them as
        one map.
    jobs : int
        Local worker processes; other than 1 makes a batch.
    scheduler : str or distributed.Client, optional
        A Dask cluster; makes a batch.
    output : str or os.PathLike, optional
        The JSON of one map, or the folder of a batch's (which needs one).
    irradiance_map : str or os.PathLike, optional
        An irradiance map to write: one map only.
    rotation : optional
        A rotation to apply to the coefficients: one map only.
    skip_unchanged : bool
        Skip unchanged outputs (:func:`shbake.batch.bake_many`): a batch only.
    summary : str or os.PathLike, optional
        A batch's summary file: a batch only.

    Returns
    -------
    Plan
        One map or a batch, and its source.

    Raises
    ------
    UsageError
        A layout's map given another number of files, workers, ``skip_unchanged`` or a
        summary for one map, an irradiance map or a rotation for a batch, a batch without
        ``output``, or an unknown layout.
    """
    inputs = [os.fspath(p) for p in inputs]
    if files_per_map(layout) > 1:
        source = map_source(inputs, layout)
        if jobs != 1 or scheduler:
            raise UsageError(f"layout={layout} bakes one map; jobs= and scheduler= are for "
                             f"several maps")
        return _one_map(source, skip_unchanged, summary)
    if len(inputs) <= 1 and jobs == 1 and not scheduler:
        return _one_map(inputs[0] if inputs else None, skip_unchanged, summary)
    if irradiance_map:
        raise UsageError("irradiance_map= takes one input")
    if rotation is not None:
        raise UsageError("a rotation takes one input (rotate the JSON files afterwards)")
    if not output:
        raise UsageError("several inputs need output=OUTPUT_FOLDER")
    return Plan(batch=True, source=tuple(inputs))

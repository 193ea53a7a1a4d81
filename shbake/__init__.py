"""shbake: spherical-harmonic irradiance baking on Mitsuba 3 and Dr.Jit.

Lighting goes in (lat-long EXR maps read exactly as Mitsuba's ``envmap`` reads them, cube
maps as crosses or six faces, angular maps; :mod:`shbake.layouts`), SH
coefficients come out (real orthonormal basis with the Condon–Shortley phase, index l(l+1)+m,
Mitsuba's y-up world frame; see :mod:`shbake.conventions`).
"""

__version__ = "0.1.0"

from .backend import BackendError, set_variant, variant  # noqa: E402
from .bake import NegativePixelsWarning, bake, load  # noqa: E402
from .basis import K, sh_eval, sh_eval_np  # noqa: E402
from .conventions import (  # noqa: E402
    dir_to_uv, latlong_directions, n_coeffs, sh_index, sh_lm, uv_to_dir)
from .envmap import LatLong, read_exr, write_exr  # noqa: E402
from .errors import InputError, OutputError  # noqa: E402
from . import formats  # noqa: E402  (the JSON schema module)
from .formats import read_json, write_json  # noqa: E402
from .irradiance import a_hat, irradiance_coeffs, quadratic_form  # noqa: E402
from .layouts import AngularMap, CubeMap, convert, resample  # noqa: E402
from .probe import (  # noqa: E402
    Probe, ProbeGrid, bake_grid, bake_probe, load_grid, measure_irradiance, save_grid)
from .project import project_latlong  # noqa: E402
from .texels import project_angular, project_cube  # noqa: E402
from .result import SH  # noqa: E402
from .rotate import (  # noqa: E402
    axis_angle, euler_zyz_to_matrix, matrix_to_euler_zyz, rotate_coeffs, rotation_matrices)

__all__ = [
    "__version__", "formats", "BackendError", "InputError", "NegativePixelsWarning", "OutputError", "LatLong", "SH",
    "a_hat", "bake", "dir_to_uv", "irradiance_coeffs", "K", "latlong_directions", "load",
    "n_coeffs", "project_latlong", "quadratic_form", "read_exr", "read_json", "set_variant",
    "sh_eval", "sh_eval_np", "sh_index", "sh_lm", "uv_to_dir", "variant", "write_exr",
    "write_json", "axis_angle", "euler_zyz_to_matrix", "matrix_to_euler_zyz", "rotate_coeffs",
    "rotation_matrices", "Probe", "ProbeGrid", "bake_grid", "bake_probe", "load_grid",
    "measure_irradiance", "save_grid", "AngularMap", "CubeMap", "convert", "resample",
    "project_angular", "project_cube",
]

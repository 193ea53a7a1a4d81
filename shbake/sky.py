"""The built-in default lighting: a clear sky with sun from Mitsuba's own ``sunsky`` emitter.

Mitsuba's ``sunsky`` (Hosek–Wilkie sky, with the sun disc) lives in a z-up local frame; shbake's
world is y up, so a world direction (x, y, z) is looked up at local (x, -z, y), a proper rotation.
Each texel holds the average of ``supersample``² stratified samples over its footprint in (u, v),
so the 0.53° sun is box-filtered into the few texels it covers instead of aliased.  Below the
horizon the sky is black (the emitter's own behaviour).
"""

from __future__ import annotations

import math

import numpy as np

from . import backend
from .conventions import angles_to_dir, uv_to_dir
from .layouts.latlong import LatLong
from .provenance import Source

#: The default sky's parameters (also recorded in each bake's ``source``).
DEFAULT = {"width": 512, "height": 256, "sun_elevation_deg": 35.0, "sun_azimuth_u": 0.3,
           "turbidity": 3.0, "albedo": 0.3, "supersample": 4}


def _world_to_local(x, y, z):
    return x, -z, y


@backend.serialized
def default_sky(width: int = DEFAULT["width"], height: int = DEFAULT["height"]) -> LatLong:
    """Render the default sky into a lat-long map (H, W, 3) float32 in Mitsuba's mapping."""
    mi = backend.mitsuba()
    import drjit as dr

    p = dict(DEFAULT, width=width, height=height)
    theta = math.radians(90.0 - p["sun_elevation_deg"])
    sun = np.array(angles_to_dir(theta, 2.0 * math.pi * p["sun_azimuth_u"]))
    emitter = mi.load_dict({"type": "sunsky", "sun_direction": mi.ScalarVector3f(*_world_to_local(*sun)),
                            "turbidity": p["turbidity"], "albedo": p["albedo"]})
    ss = p["supersample"]
    n = width * height * ss * ss
    idx = dr.arange(mi.UInt32, n)
    texel, sub = idx // (ss * ss), idx % (ss * ss)
    j, i = texel // width, texel % width
    su, sv = mi.Float(sub % ss) + 0.5, mi.Float(sub // ss) + 0.5
    u = (mi.Float(i) + su / ss) / width
    v = dr.clip((mi.Float(j) - 0.5 + sv / ss) / (height - 1), 0.0, 1.0)  # row j covers v ± ½ row
    x, y, z = uv_to_dir(u, v)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.wi = -mi.Vector3f(*_world_to_local(x, y, z))  # eval() looks along -wi
    value = np.asarray(emitter.eval(si), dtype=np.float64)  # (3, n); a texel's samples adjacent
    img = value.reshape(3, height, width, ss * ss).mean(axis=-1)  # fixed order: deterministic
    image = np.ascontiguousarray(np.moveaxis(img, 0, -1), dtype=np.float32)
    src = Source(name="default sky (Mitsuba sunsky)", **p, sun_direction=[float(s) for s in sun],
                 layout="latlong")
    return LatLong(image=image, source=src)

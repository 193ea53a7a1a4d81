"""API polish: short reprs, SH.irradiance_map's default height, the package docstring's
example, the export functions in the generated API docs."""

from __future__ import annotations

import io
import pydoc

import numpy as np

import shbake
from shbake.apidoc import markdown
from shbake.conventions import latlong_directions
from shbake.images import read_image

from helpers import sun_map, write_exr


def test_image_repr_is_short(tmp_path):
    p = write_exr(tmp_path / "sun.exr", {"RGB": sun_map(16)})
    r = repr(read_image(p))
    assert r == f"Image({str(p)!r}, exr, 16x32x3, linear Rec.709)"


def test_irradiance_map_defaults_to_a_two_to_one_map():
    sh = shbake.bake(sun_map(16), lights=1)
    e = sh.irradiance_map(32)
    assert e.shape == (16, 32, 3)
    # against E at the map's own directions (SH + lights), float32 rounding
    want = sh.irradiance_at(latlong_directions(32, 16))
    np.testing.assert_allclose(e, want, rtol=1e-6, atol=1e-6)
    assert np.array_equal(e, sh.irradiance_map(32, 16))


def test_help_opens_with_a_five_line_example():
    text = pydoc.plain(pydoc.render_doc(shbake))
    doc = shbake.__doc__.split("Example::\n\n", 1)[1].split("\n\n", 1)[0].splitlines()
    assert len(doc) == 5 and doc[0].strip() == "import shbake"
    assert "shbake.bake(" in doc[1] and "shbake.export.write(" in doc[4]
    assert text.index("import shbake") < text.index("Lighting goes in")


def test_export_functions_are_in_the_api_docs():
    api = markdown()
    assert "- `shbake.export.export(sh, to, frame=None" in api
    assert "- `shbake.export.write(sh, to, path, frame=None" in api

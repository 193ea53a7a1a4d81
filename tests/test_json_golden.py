"""The coefficient JSON does not drift: files written by an earlier shbake, kept in
``tests/data/json/``, against the same bakes today.

Each case below bakes inputs that the test makes itself (a synthetic sky as an EXR, HDR, a
horizontal cross and six faces; an array; a probe in the shipped Cornell box) inside a
temporary folder, so the recorded ``source.path`` is the same relative name everywhere.

* **Round trip, byte for byte**: reading a recorded file and writing it again gives the same
  bytes (the typed provenance and diagnostics lose and reorder nothing).
* **Fresh bakes**: today's bake of the same inputs writes the same file: the same keys in the
  same order, the same strings, and numbers equal to 1e-7 relative (an absolute 1e-9 floor).
  That tolerance is not the projection's error: Dr.Jit's LLVM kernels sum in an order set by
  the CPU's vector width, so float32 partial sums may round differently on another machine;
  on the machine that recorded the files they are equal byte for byte.

``python3 tests/test_json_golden.py`` re-records the files (only when a change of the JSON is
intended, and said in the commit).
"""

from __future__ import annotations

import json
import math
import os
import sys

import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.path.join(HERE, "data", "json")
sys.path.insert(0, os.path.dirname(HERE))

import shbake  # noqa: E402
from shbake.conventions import CUBE_FILES  # noqa: E402


def _sky(height: int = 16) -> np.ndarray:
    """A soft sky plus a Gaussian sun lobe, (H, 2H, 3) float32 (as conftest.sun_map)."""
    from shbake.conventions import latlong_directions

    d = latlong_directions(2 * height, height)
    s = np.array([0.45, 0.62, -0.64]) / np.linalg.norm([0.45, 0.62, -0.64])
    sky = (0.3 + 0.25 * d[..., 1:2]) * np.array([0.6, 0.8, 1.0])
    lobe = 40.0 * np.exp((d @ s - 1.0) / 0.25 ** 2)[..., None] * np.array([1.0, 0.9, 0.75])
    return np.ascontiguousarray(sky + lobe, dtype=np.float32)


def _inputs() -> None:
    """Write the input files into the current folder."""
    shbake.write_exr("sky.exr", _sky())
    shbake.write_image("sky.hdr", _sky())
    shbake.convert("sky.exr", "hcross", "cross.exr", size=8)
    shbake.convert("sky.exr", "faces", "faces", size=8)


def _probe():
    scene = os.path.join(os.path.dirname(HERE), "scenes", "cbox.xml")
    p = shbake.bake_probe(scene, [0.0, 0.0, 0.0], spp=4, height=8, batches=4, seed=3)
    src = p.sh.source.with_(scene="cbox.xml")  # the recorded file names the scene, not a path
    return type(p.sh)(radiance=p.sh.radiance, std_error=p.sh.std_error, source=src,
                      diagnostics=p.sh.diagnostics, lights=p.sh.lights)


#: name -> the SH it records (baked in a folder holding :func:`_inputs`).
CASES = {
    "plain": lambda: shbake.bake("sky.exr"),
    "windowed": lambda: shbake.bake("sky.exr", l_max=4, window="auto"),
    "lit": lambda: shbake.bake("sky.exr", lights=1),
    "lit_windowed": lambda: shbake.bake("sky.exr", lights="auto", window="hann"),
    "policies": lambda: shbake.bake("sky.exr", clamp=20.0, clamp_negative=True, mirror="x",
                                    l_max=3),
    "rotated": lambda: shbake.bake("sky.exr").rotated(shbake.axis_angle([0, 1, 0], 90.0)),
    "hdr": lambda: shbake.bake("sky.hdr"),
    "cross": lambda: shbake.bake("cross.exr", lights=1),
    "faces": lambda: shbake.bake([os.path.join("faces", f"{f}.exr") for f in CUBE_FILES],
                                 layout="faces"),
    "array": lambda: shbake.bake(_sky(), l_max=1),
    "no_diagnostics": lambda: shbake.bake("sky.exr", diagnostics=False),
    "probe": _probe,
}


def _text(sh) -> str:
    from shbake import jsonio

    return jsonio.dumps(sh)


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    folder = tmp_path_factory.mktemp("golden")
    old = os.getcwd()
    os.chdir(folder)
    try:
        _inputs()
        return {name: _text(make()) for name, make in CASES.items()}
    finally:
        os.chdir(old)


def _recorded(name: str) -> str:
    with open(os.path.join(DATA, f"{name}.json"), encoding="utf-8") as fh:
        return fh.read()


def _same(a, b, where: str = "") -> None:
    """Equal JSON values: keys in order, strings and integers exact, floats to 1e-7."""
    assert type(a) is type(b) or {type(a), type(b)} <= {int, float}, where
    if isinstance(a, dict):
        assert list(a) == list(b), f"{where}: keys {list(a)} != {list(b)}"
        for k in a:
            _same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert math.isclose(a, b, rel_tol=1e-7, abs_tol=1e-9), f"{where}: {a!r} != {b!r}"
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


@pytest.mark.parametrize("name", list(CASES))
def test_a_recorded_file_is_written_back_byte_for_byte(name, tmp_path):
    text = _recorded(name)
    path = tmp_path / "again.json"
    (tmp_path / "in.json").write_text(text, encoding="utf-8")
    shbake.write_json(shbake.read_json(tmp_path / "in.json"), path)
    assert path.read_text(encoding="utf-8") == text


@pytest.mark.parametrize("name", list(CASES))
def test_todays_bake_writes_the_recorded_file(name, baked):
    _same(json.loads(baked[name]), json.loads(_recorded(name)), name)


if __name__ == "__main__":  # re-record (see the module docstring)
    import tempfile

    os.makedirs(DATA, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        os.chdir(tmp)
        _inputs()
        for case, make in CASES.items():
            with open(os.path.join(DATA, f"{case}.json"), "w", encoding="utf-8") as fh:
                fh.write(_text(make()))
            print("recorded", case)

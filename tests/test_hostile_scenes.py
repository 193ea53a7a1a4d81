"""Hostile scenes and failed sets of outputs, from the attacker's side.

Scenes: a scene that cannot light compare's sphere with the map, a mesh file that is missing,
a Mitsuba report of several lines; ``probe``, ``grid`` and ``compare --scene`` each say in one
line what is wrong with the scene, with Mitsuba's whole message, and never name shbake's
temporary copy of the map.  The reference for "the whole message" is Mitsuba's own exception
text for the same scene; for "where the missing file is looked for" it is Mitsuba itself: the
file put at the path the message names makes the scene load.

Sets of outputs (cube faces, compare's report, a bake's JSON and map): a full disk, reproduced
with ``RLIMIT_FSIZE`` in a child process (SIGXFSZ ignored, so a write past the limit fails with
EFBIG), or a rename that fails, reproduced by failing ``os.replace``, leaves no folder the
command made, the old files as they were (the same inodes), no temporary file, and one line
naming the output and the OS reason.  Scenes and maps are tiny; nothing here renders.
"""

from __future__ import annotations

import errno
import os
import subprocess
import sys
import tempfile

import numpy as np
import pytest

import shbake
from shbake import atomic, layouts
from shbake.baking import write_outputs
from shbake.conventions import CUBE_FILES

from helpers import PROCESS_TIMEOUT, ROOT, run_cli, sun_map, write_exr

# ---------------------------------------------------------------- scenes

#: A tiny scene that uses compare's three parameters (with defaults, so that probe and grid,
#: which substitute none, load it too); ``{body}`` is its lights and shapes.
SCENE = """<scene version="3.0.0">
    <default name="envmap" value="sky.exr"/>
    <default name="spp" value="4"/>
    <default name="size" value="8"/>
    <integrator type="path"/>
    <sensor type="perspective">
        <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm"><integer name="width" value="$size"/><integer name="height" value="$size"/></film>
    </sensor>
    {body}
</scene>
"""
ENVMAP = '<emitter type="envmap"><string name="filename" value="$envmap"/></emitter>'
SPHERE = '<shape type="sphere"><float name="radius" value="0.5"/></shape>'
TEXTURED = ('<shape type="sphere"><bsdf type="diffuse"><texture type="bitmap" name="reflectance">'
            '<string name="filename" value="$envmap"/></texture></bsdf></shape>')

COMMANDS = {
    "compare": ["compare", "{map}", "--scene", "{scene}", "--spp", "4", "--passes", "2",
                "--size", "8", "-o", "{out}/report"],
    "probe": ["probe", "{scene}", "--at", "0,0,2", "--spp", "16", "--batches", "2",
              "--height", "8", "-o", "{out}/p.json"],
    "grid": ["grid", "{scene}", "--bbox", "0,0,2,0,0,2", "--res", "1,1,1", "--spp", "16",
             "--batches", "2", "--height", "8", "-o", "{out}/g.npz"],
}


def _scene(folder, body: str, name: str = "scene.xml", template: str = SCENE):
    """A scene file in ``folder`` (with the sky.exr its default names, values in [0, 1] so that
    a bitmap texture of it does not warn)."""
    folder.mkdir(parents=True, exist_ok=True)
    write_exr(folder / "sky.exr", {"RGB": np.full((8, 16, 3), 0.5, np.float32)})
    path = folder / name
    path.write_text(template.format(body=body))
    return path


def _run(tmp_path, command: str, scene, cwd=None):
    """Run ``command`` on ``scene`` (outputs into a fresh tmp_path/out); (result, out folder)."""
    out = tmp_path / "out"
    out.mkdir()
    sky = write_exr(tmp_path / "map.exr", {"RGB": np.full((8, 16, 3), 0.5, np.float32)})
    argv = [a.format(map=sky, scene=scene, out=out) for a in COMMANDS[command]]
    return run_cli(*argv, cwd=cwd), out


def _one_clean_line(r, out):
    """Exit 2, one line, no temporary name (shbake's temporary folders are shbake-*, its staged
    files *.tmp*), no Mitsuba source tag, nothing written."""
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "shbake-" not in r.stderr and ".tmp" not in r.stderr, r.stderr
    assert ".cpp:" not in r.stderr and r.stderr[:-1].isprintable(), r.stderr
    assert list(out.iterdir()) == []


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_missing_mesh_is_named_where_mitsuba_looks_for_it(tmp_path, command):
    """The message was cut at 200 characters, and Mitsuba names a mesh by its base name only;
    now the scene (as given, relative to the working folder), Mitsuba's whole message, and the
    mesh as the scene names it with the path Mitsuba looked for (against the scene's folder,
    not the working one): putting the file there makes the scene load."""
    mesh = "meshes/" + "m" * 150 + ".obj"  # a long name: a message of more than 200 characters
    scene = _scene(tmp_path / "scenes", ENVMAP + SPHERE +
                   f'<shape type="obj"><string name="filename" value="{mesh}"/></shape>')
    r, out = _run(tmp_path, command, os.path.join("scenes", "scene.xml"), cwd=tmp_path)
    _one_clean_line(r, out)
    assert r.stderr.startswith(f"shbake {command}: error: scenes/scene.xml: Mitsuba could not "
                               f"load the scene ("), r.stderr
    where = tmp_path / "scenes" / mesh
    assert f"; not found: {mesh} (looked for as {where}))" in r.stderr, r.stderr
    assert len(r.stderr) > 200
    where.parent.mkdir()
    where.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert shbake.backend.mitsuba().load_file(str(scene)) is not None  # Mitsuba finds it there


def _mitsuba_error(scene, **params) -> str:
    mi = shbake.backend.mitsuba()
    with pytest.raises(RuntimeError) as e:
        mi.load_file(str(scene), **params)
    return str(e.value)


@pytest.mark.parametrize("command", ["probe", "grid"])
def test_a_report_of_several_lines_is_kept_whole_on_one_line(tmp_path, command):
    """Mitsuba reports an unreferenced property in two lines (where, then the property); the
    old message kept only the last ('- float "bogus": 1').  Every line of Mitsuba's own text is
    in the one line now, less Mitsuba's source tag and the scene's path (named first)."""
    import re

    scene = _scene(tmp_path / "s", '<emitter type="constant"><float name="bogus" value="1"/>'
                   '</emitter>' + SPHERE)
    raw = _mitsuba_error(scene)
    assert raw.count("\n") >= 1, raw  # the case is what it claims: several lines
    r, out = _run(tmp_path, command, scene)
    _one_clean_line(r, out)
    for line in raw.splitlines():
        content = re.sub(r"^\s*(\[[\w.]+:\d+\]\s*)?(- )?", "", line)
        content = re.sub(r"^(While loading|Error while loading|At) .+? \((line \d+, col \d+)\):\s*",
                         r"\2: ", content)
        assert content.strip() in r.stderr, (content, r.stderr)


@pytest.mark.parametrize("command", ["probe", "grid"])
def test_an_undefined_parameter_says_the_scene_is_loaded_as_it_is(tmp_path, command):
    no_default = SCENE.replace('<default name="envmap" value="sky.exr"/>', "")
    scene = _scene(tmp_path / "s", ENVMAP + SPHERE, template=no_default)
    r, out = _run(tmp_path, command, scene)
    _one_clean_line(r, out)
    assert "undefined parameter: $envmap" in r.stderr, r.stderr
    assert "loads the scene as it is, so give each $parameter a default" in r.stderr


#: Scenes in which compare's map lights nothing: (body, what the message says).
UNLIT = {
    "no $envmap": ('<emitter type="constant"/>' + SPHERE, "the scene has no $envmap parameter; "),
    "$envmap as a texture": ('<emitter type="constant"/>' + TEXTURED,
                             "the scene has a ConstantBackgroundEmitter environment, so the map "
                             "does not light it; "),
    "an envmap of another file": ('<emitter type="envmap"><string name="filename" '
                                  'value="sky.exr"/></emitter>' + TEXTURED,
                                  "the scene has an envmap emitter that reads another file, so "
                                  "the map does not light it; "),
}


@pytest.mark.parametrize("case", sorted(UNLIT))
def test_compare_says_why_the_map_does_not_light_the_scene(tmp_path, case):
    """A scene without $envmap named a temporary file, and one that used $envmap for a texture
    rendered a sphere the map did not light; each is refused by what the scene lacks."""
    body, says = UNLIT[case]
    scene = _scene(tmp_path / "s", body)
    r, out = _run(tmp_path, "compare", scene)
    _one_clean_line(r, out)
    assert f"error: {scene}: {says}shbake puts the map into an envmap emitter whose filename " \
           f"is $envmap: <emitter type=\"envmap\">" in r.stderr, r.stderr


def test_a_scene_that_misuses_envmap_never_names_the_temporary_map(tmp_path):
    """$envmap as a PLY mesh: Mitsuba's message quotes the file it read (shbake's temporary
    EXR) and some of its bytes; the message says $envmap instead, and escapes the bytes."""
    scene = _scene(tmp_path / "s", ENVMAP + '<shape type="ply"><string name="filename" '
                   'value="$envmap"/></shape>')
    r, out = _run(tmp_path, "compare", scene)
    _one_clean_line(r, out)
    assert f"error: {scene}: Mitsuba could not load the scene (" in r.stderr
    assert 'PLY file "$envmap"' in r.stderr, r.stderr


def test_a_scene_that_is_a_folder_or_missing(tmp_path):
    (tmp_path / "dir.xml").mkdir()
    r, out = _run(tmp_path, "probe", tmp_path / "dir.xml")
    _one_clean_line(r, out)
    assert f"{tmp_path / 'dir.xml'}: a folder, not a scene file" in r.stderr

# ---------------------------------------------------------------- full disks


def _limited(limit_bytes: int):
    """preexec_fn: files may grow to ``limit_bytes``, and a write past it fails with EFBIG
    instead of killing the process (SIGXFSZ ignored): a full disk, reproducibly."""
    import resource
    import signal

    def apply():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
    return apply


def _full_disk(limit: int, argv=None, script=None, env=None):
    """The command line (``argv``) or a Python ``script`` in a child process whose files may
    not grow past ``limit`` bytes."""
    cmd = [sys.executable, os.path.join(ROOT, "cli.py"), *map(str, argv)] if script is None \
        else [sys.executable, "-c", script]
    e = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    e.update(env or {})
    return subprocess.run(cmd, capture_output=True, text=True, env=e, timeout=PROCESS_TIMEOUT,
                          preexec_fn=_limited(limit))


def _tree(folder) -> dict:
    """Every file under ``folder``: relative path → (bytes, inode)."""
    out = {}
    for root, _, names in os.walk(folder):
        for n in names:
            p = os.path.join(root, n)
            out[os.path.relpath(p, folder)] = (open(p, "rb").read(), os.stat(p).st_ino)
    return out


def _six_faces(folder):
    """Six 16x16 face files, all flat but +Z (noise: 3.4 kB zipped, the others 0.4 kB), so a
    2 kB limit fails the fifth face after four are written."""
    folder.mkdir()
    rng = np.random.default_rng(5)
    paths = []
    for name in CUBE_FILES:
        img = rng.uniform(0, 1, (16, 16, 3)) if name == "pz" else np.full((16, 16, 3), 0.5)
        paths.append(write_exr(folder / f"{name}.exr", {"RGB": img.astype(np.float32)}))
    return paths


@pytest.mark.parametrize("existing", [False, True], ids=["new folder", "old faces"])
def test_a_full_disk_during_convert_to_faces_leaves_nothing(tmp_path, existing):
    """The folder was left (empty) and the message named a temporary file of a temporary
    file; now a new folder (two levels of it here) is gone again, old faces are the same files
    byte for byte, and the message names the face that failed and the OS reason."""
    faces = _six_faces(tmp_path / "in")
    out = tmp_path / "out" / "cube"
    if existing:
        out.mkdir(parents=True)
        for name in CUBE_FILES:
            (out / f"{name}.exr").write_bytes(b"old " + name.encode())
    before = _tree(tmp_path)
    r = _full_disk(2000, ["convert", *faces, "--layout", "faces", "--to", "faces", "-o",
                          f"{out}/"])
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert r.stderr == f"shbake convert: error: {out}/pz.exr: cannot write (File too large)\n"
    assert _tree(tmp_path) == before
    assert existing or not (tmp_path / "out").exists()


def _report_script(folder, big: str) -> str:
    """A child's script: a compare report of 32x32 images, flat but ``big`` (noise, or a long
    metric), written into ``folder``; prints the OutputError."""
    return f"""
import numpy as np
from shbake import compare, errors
rng = np.random.default_rng(2)
flat = np.full((32, 32, 3), 0.5, np.float32)
noisy = rng.uniform(0, 1, (32, 32, 3)).astype(np.float32)
metrics = {{"noise_rel_rmse": 0.01, "rel_rmse": 0.02, "excess_rel_rmse": 0.017,
           "predicted_truncation_rel_rmse": 0.015, "l_max": 2, "spp": 16, "passes": 2,
           "predicted_truncation_rel_rmse_sphere": 0.02, "size": 32, "pixels": 1024}}
if {big!r} == "metrics.json":
    metrics["note"] = "x" * 400000
rep = compare.Report(groundtruth=noisy if {big!r} == "groundtruth.exr" else flat, sh=flat,
                     error=noisy if {big!r} == "error.exr" else 0 * flat,
                     coverage=np.ones((32, 32)), mask=np.ones((32, 32), bool), metrics=metrics)
try:
    compare.write_report(rep, {os.fspath(folder)!r})
except errors.OutputError as e:
    print(e)
"""


@pytest.mark.parametrize("existing", [False, True], ids=["new folder", "old report"])
@pytest.mark.parametrize("big", ["groundtruth.exr", "error.exr", "metrics.json"])
def test_a_compare_report_that_cannot_be_written_is_one_line(tmp_path, big, existing):
    """The message was nested (an error naming a temporary file inside an error naming
    another); now it is the report's file and the OS reason, and nothing changed: the first,
    fourth and last file of the set fail (the limit is above every other file)."""
    folder = tmp_path / "report"
    if existing:
        folder.mkdir()
        for name in ("groundtruth.exr", "sh.exr", "error.exr", "mask.exr", "sheet.png",
                     "metrics.json"):
            (folder / name).write_bytes(b"old " + name.encode())
    before = _tree(tmp_path)
    limit = 100_000 if big == "metrics.json" else 8000  # the noisy 32x32 EXR is 12 kB
    r = _full_disk(limit, script=_report_script(folder, big))
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert r.stdout == f"{folder / big}: cannot write (File too large)\n"
    assert _tree(tmp_path) == before


@pytest.mark.parametrize("ext", [".exr", ".png"])
def test_a_full_disk_during_bake_keeps_both_old_files(tmp_path, ext):
    """bake's JSON and irradiance map are one set: the map (first) failing, or the JSON
    failing after a small map was written, leaves both old files."""
    src = write_exr(tmp_path / "sky.exr", {"RGB": sun_map(16)})
    js, img = tmp_path / "out.json", tmp_path / f"map{ext}"
    js.write_bytes(b"old json")
    img.write_bytes(b"old map")
    before = _tree(tmp_path)
    for size, failed in (("256x128", img), ("16x8", js)):  # a 16x8 map is under the limit
        r = _full_disk(2000, ["bake", src, "-o", js, "--irradiance-map", img, "--size", size])
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert r.stderr == f"shbake bake: error: {failed}: cannot write (File too large)\n"
        assert _tree(tmp_path) == before


def test_an_exr_cut_short_by_a_full_disk_is_an_error(tmp_path):
    """OpenEXR's binding reported no error when the last of its buffered bytes could not be
    written: an uncompressed 16x32 EXR was committed cut at the limit, and compare's map for
    Mitsuba, cut so, was blamed on the scene.  Now both are write errors, the old file is
    kept, and the temporary folder compare used is empty again."""
    out = tmp_path / "out.exr"
    out.write_bytes(b"old")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    script = f"""
import numpy as np
from shbake import errors, exr, render
img = np.random.default_rng(3).uniform(0, 1, (16, 32, 3)).astype(np.float32)
for call in (lambda: exr.write_exr({os.fspath(out)!r}, img, compression="NO"),
             lambda: render.load_scene(render.DEFAULT_SCENE, img, 4, 8)):
    try:
        call()
        print("no error")
    except errors.OutputError as e:
        print(e)
"""
    r = _full_disk(2000, script=script, env={"TMPDIR": str(tmp)})
    assert r.returncode == 0, r.stderr
    wrote, handed = r.stdout.splitlines()
    assert wrote == f"{out}: cannot write (File too large)"
    assert handed == (f"cannot write the map Mitsuba reads into the temporary folder {tmp} (File "
                      f"too large); free space there or set TMPDIR to another folder")
    assert out.read_bytes() == b"old" and sorted(os.listdir(tmp_path)) == ["out.exr", "tmp"]
    assert os.listdir(tmp) == []

# ---------------------------------------------------------------- renames that fail


def _faces_pixels():
    return np.random.default_rng(4).uniform(0, 1, (6, 8, 8, 3)).astype(np.float32)


@pytest.mark.parametrize("failure", [OSError(errno.EIO, "Input/output error"), KeyboardInterrupt()],
                         ids=["EIO", "interrupt"])
@pytest.mark.parametrize("at", [1, 4, 6])
@pytest.mark.parametrize("existing", [False, True], ids=["new folder", "old faces"])
def test_a_rename_that_fails_puts_every_output_back(tmp_path, monkeypatch, at, failure, existing):
    """Six faces are renamed into place one by one; the fourth failing (an I/O error, or an
    interrupt between two renames) left three new faces and three old ones (and, for an
    OSError, a traceback).  Now the renamed ones are put back: the old files, the same
    inodes, or no file and no folder where there was none; the message names the face."""
    folder = tmp_path / "faces"
    if existing:
        folder.mkdir()
        for name in CUBE_FILES:
            (folder / f"{name}.exr").write_bytes(b"old " + name.encode())
    before = _tree(tmp_path)
    real, renames = os.replace, []

    def flaky(src, dst):
        renames.append(dst)
        if len(renames) == at:
            raise failure
        return real(src, dst)
    monkeypatch.setattr(os, "replace", flaky)
    with pytest.raises(type(failure)) as e:
        layouts.get("faces").write(folder, _faces_pixels(), {}, "float32")
    monkeypatch.undo()
    assert [os.path.basename(p) for p in renames[:at]] == [f"{n}.exr" for n in CUBE_FILES[:at]]
    if isinstance(failure, OSError):
        assert isinstance(e.value, shbake.OutputError)
        failed = folder / f"{CUBE_FILES[at - 1]}.exr"
        assert str(e.value) == f"{failed}: cannot write (Input/output error)"
    assert _tree(tmp_path) == before
    assert existing or not folder.exists()
    assert not atomic._STAGED  # nothing is left staged


def test_a_writer_in_a_set_writes_its_staged_file_in_place(tmp_path, monkeypatch):
    """Each face's EXR writer is itself atomic: it staged a temporary file of the staged file
    (12 files for six faces, and the doubly nested name in a message).  Now one per output."""
    made, real = [], tempfile.mkstemp

    def counting(*args, **kw):
        made.append(kw.get("prefix"))
        return real(*args, **kw)
    monkeypatch.setattr(tempfile, "mkstemp", counting)
    layouts.get("faces").write(tmp_path / "faces", _faces_pixels(), {}, "float32")
    assert sorted(made) == sorted(f".{n}.exr." for n in CUBE_FILES)
    made.clear()
    sh = shbake.bake(np.ones((8, 16, 3), np.float32))
    write_outputs(sh, str(tmp_path / "a.json"), str(tmp_path / "a.png"), (16, 8))
    assert sorted(made) == [".a.json.", ".a.png."]
    monkeypatch.undo()
    assert sorted(os.listdir(tmp_path)) == ["a.json", "a.png", "faces"]
    assert sorted(os.listdir(tmp_path / "faces")) == sorted(f"{n}.exr" for n in CUBE_FILES)

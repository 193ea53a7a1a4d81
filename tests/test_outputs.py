"""Outputs never destroy what they should not (shbake.atomic and the command line's output
checks; from the hostile-file-system issue): only regular files are replaced (a symlink is
written through, a device is refused), a replaced file keeps its mode, a name at the file
system's limit works, a set of files is committed together or not at all, and an output that
is an input, or two outputs on one path, is refused before any work, with nothing written."""

import os
import re
import stat

import pytest

import shbake
from shbake.atomic import write_text
from tests.helpers import ROOT, run_cli, sun_map, write_exr


def test_device_nodes_are_refused_and_symlinks_written_through(tmp_path):
    with pytest.raises(shbake.OutputError, match=r"/dev/null: cannot write \(is a character device; "
                                                 r"shbake replaces only regular files\)"):
        write_text("/dev/null", "x")
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)  # still the device
    real = tmp_path / "real.json"
    real.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    write_text(link, "new")
    assert link.is_symlink() and real.read_text() == "new"  # the link stays a link
    r = run_cli("bake", "-o", "/dev/null", "-q")
    assert r.returncode == 2 and "is a character device" in r.stderr


def test_replaced_files_keep_their_mode_and_long_names_work(tmp_path):
    p = tmp_path / "e.json"
    p.write_text("old")
    os.chmod(p, 0o640)
    write_text(p, "new")
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o640 and p.read_text() == "new"
    long = tmp_path / ("a" * 250 + ".json")  # 255 bytes: the usual NAME_MAX
    write_text(long, "x")
    assert long.read_text() == "x" and sorted(os.listdir(tmp_path)) == sorted(["e.json", long.name])


def test_outputs_that_are_inputs_or_collide_are_refused_first(tmp_path):
    src = write_exr(tmp_path / "x.exr", {"RGB": sun_map(8)})
    before = open(src, "rb").read()
    r = run_cli("bake", src, "-o", src)  # refused twice over: an input, and JSON under .exr
    assert r.returncode == 2 and "x.exr: -o ends in .exr, but the file is text (.json)" in r.stderr
    assert open(src, "rb").read() == before
    named = tmp_path / "x.json"  # an input named like JSON: still never overwritten
    os.link(src, named)
    r = run_cli("bake", named, "-o", named)
    assert r.returncode == 2 and "x.json: -o is also an input; choose another output" in r.stderr
    assert open(named, "rb").read() == before
    os.unlink(named)
    out = tmp_path / "same"
    r = run_cli("bake", src, "-o", out, "--irradiance-map", out)
    assert r.returncode == 2 and "-o and --irradiance-map name one file" in r.stderr
    assert not out.exists()
    js = tmp_path / "e.json"
    shbake.write_json(shbake.bake(src), js)
    r = run_cli("rotate", js, "-o", js, "--axis", "0,1,0", "--angle", "10")
    assert r.returncode == 2 and "is also an input" in r.stderr
    r = run_cli("convert", src, "--to", "hcross", "-o", src)
    assert r.returncode == 2 and "is also an input" in r.stderr and open(src, "rb").read() == before
    r = run_cli("diff", src, src, "--diff-image", src)
    assert r.returncode == 2 and "--diff-image is also an input" in r.stderr
    assert sorted(os.listdir(tmp_path)) == ["e.json", "x.exr"]


def test_a_set_of_files_is_committed_together_or_not_at_all(tmp_path):
    """atomic.files, the one primitive behind every multi-file output (bake's JSON and
    irradiance map, compare's report, cube faces): a failure in the block leaves every old file
    byte for byte, no staged file, and no folder that it created; an OSError names the output,
    never a staged file; a block that succeeds replaces them all."""
    import errno

    from shbake import atomic

    old = {"a.json": "old a", "b.exr": "old b"}
    for name, text in old.items():
        (tmp_path / name).write_text(text)
    paths = {name: tmp_path / name for name in old}
    full = rf"^{re.escape(str(tmp_path))}: cannot write \(No space left on device\)$"
    with pytest.raises(shbake.OutputError, match=full):
        with atomic.files(paths, folder=tmp_path) as staged:
            assert sorted(staged) == sorted(old) and all(os.path.exists(p) for p in staged.values())
            open(staged["a.json"], "w").write("new a")
            raise OSError(errno.ENOSPC, "No space left on device")
    assert {n: (tmp_path / n).read_text() for n in old} == old
    assert sorted(os.listdir(tmp_path)) == sorted(old)
    with pytest.raises(shbake.OutputError, match=rf"^{re.escape(str(tmp_path / 'b.exr'))}: cannot write"):
        with atomic.files(paths) as staged:  # an error naming a staged file names its output
            raise shbake.OutputError(f"{staged['b.exr']}: cannot write (Input/output error)")
    with pytest.raises(KeyboardInterrupt):
        with atomic.files({"x": tmp_path / "new" / "x.exr"}, folder=tmp_path / "new"):
            raise KeyboardInterrupt
    assert sorted(os.listdir(tmp_path)) == sorted(old)  # the folder it made is gone too
    with atomic.files(dict(paths, skipped=None)) as staged:
        assert "skipped" not in staged
        for name, tmp in staged.items():
            open(tmp, "w").write("new " + name)
    assert {n: (tmp_path / n).read_text() for n in old} == {n: "new " + n for n in old}
    long = tmp_path / ("a." + "x" * 250)  # a 252-byte extension: the staged name still fits
    with atomic.files({"long": long}) as staged:
        open(staged["long"], "w").write("x")
    assert long.read_text() == "x" and sorted(os.listdir(tmp_path)) == sorted([*old, long.name])


def test_an_output_named_as_another_kind_of_file_is_refused_first(tmp_path):
    """JSON under an image's extension (or a grid under JSON's), a grid to stdout, and a file
    name for convert's folder of faces are refused before any work, naming the output; a
    probe given to write_json writes its coefficients."""
    src = write_exr(tmp_path / "x.exr", {"RGB": sun_map(8)})
    for argv in (("bake", src, "-o", tmp_path / "b.exr"), ("bake", src, "-o", tmp_path / "b.jpg"),
                 ("bake", src, "--to", "threejs", "-o", tmp_path / "p.png")):
        r = run_cli(*argv)
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert "but the file is text (.json)" in r.stderr, r.stderr
    scene = os.path.join(ROOT, "scenes", "cbox.xml")
    grid = ("grid", scene, "--bbox=-0.5,-0.5,-0.5,0.5,0.5,0.5", "--res", "1,1,1", "--spp", "4",
            "--height", "8", "--batches", "4")
    r = run_cli(*grid, "-o", tmp_path / "g.json")
    assert r.returncode == 2 and "is a probe grid (.npz)" in r.stderr, r.stderr
    r = run_cli(*grid, "-o", "-")
    assert r.returncode == 2 and "a grid is a binary .npz file" in r.stderr and r.stdout == ""
    r = run_cli("convert", src, "--to", "faces", "-o", tmp_path / "f.exr")
    assert r.returncode == 2 and "is a folder of its 6 files" in r.stderr, r.stderr
    assert sorted(os.listdir(tmp_path)) == ["x.exr"]
    probe = shbake.bake_probe(scene, (0.0, 0.0, 0.0), spp=4, height=8, batches=4)
    shbake.write_json(probe, tmp_path / "p.json")
    assert (tmp_path / "p.json").read_text() == shbake.jsonio.dumps(probe.sh)
    with pytest.raises(shbake.UsageError, match="sh must be coefficients"):
        shbake.write_json({"radiance": []}, tmp_path / "q.json")

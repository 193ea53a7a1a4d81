"""The command line end to end: default bake, JSON schema, irradiance map, exit codes, one-line
errors, no partial output, the libLLVM guard, and the console script."""

import glob
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

import shbake
from shbake import conventions as cv
from tests.helpers import PROCESS_TIMEOUT, ROOT, run_cli, run_process, write_exr


@pytest.fixture
def env_exr(tmp_path, rng):
    img = rng.uniform(0.0, 2.0, (16, 32, 3)).astype(np.float32)
    img[4, 7] = 50.0
    return write_exr(tmp_path / "env.exr", {"RGB": img}), img


def test_default_bake_prints_nine_irradiance_coefficients():
    r = run_cli("bake")
    assert r.returncode == 0, r.stderr
    rows = [ln.split() for ln in r.stdout.splitlines() if ln.split() and ln.split()[0].isdigit()]
    assert [int(x[0]) for x in rows] == list(range(9))
    sh = shbake.bake(None, l_max=2)  # same default sky in-process: same numbers
    vals = np.array([[float(v) for v in x[3:6]] for x in rows])
    assert np.allclose(vals, sh.irradiance, rtol=1e-5)
    assert "default sky" in r.stdout


def test_bake_json_schema_and_irradiance_map(tmp_path, env_exr):
    path, img = env_exr
    out, irr = tmp_path / "env.json", tmp_path / "irr.exr"
    r = run_cli("bake", path, "-o", out, "--lmax", "4", "--irradiance-map", irr, "--size", "64x32")
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    for key, want in [("format", "shbake.sh/1"), ("l_max", 4),
                      ("basis", "real-orthonormal-condon-shortley"), ("order", "l(l+1)+m"),
                      ("frame", "mitsuba-world-y-up")]:
        assert data[key] == want
    rad, e = np.array(data["radiance"]), np.array(data["irradiance"])
    assert rad.shape == (25, 3) and e.shape == (25, 3)
    assert np.array_equal(rad, shbake.bake(img, l_max=4).radiance)  # bit-identical to the API
    assert np.allclose(e, shbake.irradiance_coeffs(rad), rtol=1e-15)
    assert data["source"]["path"] == path and data["source"]["width"] == 32
    emap = shbake.read_exr(irr).pixels
    assert emap.shape == (32, 64, 3)
    sh = shbake.read_json(out)
    assert np.allclose(emap, sh.irradiance_at(cv.latlong_directions(64, 32)), rtol=1e-6)
    assert sorted(os.listdir(tmp_path)) == ["env.exr", "env.json", "irr.exr"]  # no temp files


def test_json_is_deterministic(tmp_path, env_exr):
    path, _ = env_exr
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert run_cli("bake", path, "-o", a, "-q").returncode == 0
    assert run_cli("bake", path, "-o", b, "-q").returncode == 0
    assert a.read_bytes() == b.read_bytes()


@pytest.mark.parametrize("args,pattern", [
    (["bake", "--lmax", "-1"], r"--lmax must be in \[0, 32\], got -1"),
    (["bake", "--lmax", "two"], r"--lmax must be an integer in \[0, 32\], got 'two'"),
    (["bake", "--size", "big"], r"--size must be WIDTHxHEIGHT"),
    (["frobnicate"], r"invalid choice: 'frobnicate'"),
])
def test_usage_errors_exit_2_one_line(args, pattern):
    r = run_cli(*args)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and __import__("re").search(pattern, r.stderr)


def test_input_errors_exit_2_and_write_nothing(tmp_path):
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 64)
    out = tmp_path / "out.json"
    for src in (bad, tmp_path / "missing.exr"):
        r = run_cli("bake", src, "-o", out)
        assert r.returncode == 2
        assert r.stderr.count("\n") == 1 and str(src) in r.stderr and "Traceback" not in r.stderr
        assert not out.exists()
    assert sorted(os.listdir(tmp_path)) == ["bad.exr"]


def test_output_folder_that_cannot_be_made_fails_before_work(tmp_path, env_exr):
    path, _ = env_exr
    (tmp_path / "nope").write_text("")  # a file where the folder would be
    r = run_cli("bake", path, "-o", tmp_path / "nope" / "x.json")
    assert r.returncode == 2 and "is not a folder" in r.stderr and r.stderr.count("\n") == 1


def test_existing_output_survives_failure(tmp_path):
    out = tmp_path / "keep.json"
    out.write_text("precious")
    r = run_cli("bake", tmp_path / "missing.exr", "-o", out)
    assert r.returncode == 2 and out.read_text() == "precious"


def _libllvm(versions: str):
    cands = sorted(glob.glob(f"/usr/lib/*/libLLVM-{versions}.so*") + glob.glob(f"/usr/lib/libLLVM-{versions}.so*"))
    return cands[0] if cands else None


@pytest.mark.skipif(_libllvm("1[56]") is None, reason="no libLLVM 15 or 16 on this machine to try")
def test_old_libllvm_gives_a_message_not_an_abort(tmp_path):
    """Dr.Jit loads libLLVM 15/16 and reports its version; with them its kernels abort the
    process.  shbake asks drjit.detail.llvm_version() first and stops with a message."""
    # a process: a backend that cannot load, and DRJIT_LIBLLVM_PATH is read at start-up
    r = run_process("bake", env={"DRJIT_LIBLLVM_PATH": _libllvm("1[56]")})
    assert r.returncode == 3, (r.returncode, r.stderr)  # an abort would be -6 / 134
    assert "found libLLVM 1" in r.stderr and "libllvm19" in r.stderr
    assert "DRJIT_LIBLLVM_PATH" in r.stderr and "LLVM ERROR" not in r.stderr


def test_libllvm_named_older_than_15_refused_before_loading(tmp_path):
    fake = tmp_path / "libLLVM-14.so.1"  # never loaded: the name is enough
    fake.write_bytes(b"")
    # a process: the libLLVM path is read at start-up
    r = run_process("bake", env={"DRJIT_LIBLLVM_PATH": str(fake)})
    assert r.returncode == 3 and "is libLLVM 14" in r.stderr and r.stderr.count("\n") == 1


def test_missing_libllvm_gives_a_message(tmp_path):
    # a process: a backend that cannot load
    r = run_process("bake", env={"DRJIT_LIBLLVM_PATH": str(tmp_path / "libLLVM-none.so")})
    assert r.returncode == 3 and "could not load libLLVM" in r.stderr


@pytest.mark.skipif(shutil.which("shbake") is None, reason="package not installed (pip install -e .)")
def test_console_script():
    # a process: the installed console script
    r = subprocess.run(["shbake", "--version"], capture_output=True, text=True, timeout=PROCESS_TIMEOUT)
    assert r.returncode == 0 and r.stdout.strip() == f"shbake {shbake.__version__}"


def test_console_script_exits_without_teardown_but_flushed(tmp_path):
    """cli.run() leaves by os._exit once main() returns: the piped output must still be all
    there (it is flushed first), the status main()'s, and a reader that closed its end of the
    pipe gives exit 1 and no traceback (a normal exit printed 'Exception ignored ...')."""
    out = tmp_path / "a.json"
    assert run_cli("bake", "-o", out, "-q").returncode == 0
    r = run_cli("info", out)
    assert r.returncode == 0 and r.stdout.endswith("\n") and len(r.stdout.splitlines()) > 3
    assert run_cli("info").returncode == 2
    read, write = os.pipe()
    os.close(read)  # nobody reads: the first flush gets EPIPE
    # processes: the console script's own exit (os._exit, its flush into a closed pipe, cProfile's)
    p = subprocess.run([sys.executable, os.path.join(ROOT, "cli.py"), "info", str(out)],
                       stdout=write, stderr=subprocess.PIPE, text=True, timeout=PROCESS_TIMEOUT)
    os.close(write)
    assert p.returncode == 1 and "Traceback" not in p.stderr and "Exception" not in p.stderr, p.stderr
    # under a profiler the exit is a normal one: cProfile writes its file at exit
    prof = tmp_path / "run.prof"
    r = subprocess.run([sys.executable, "-m", "cProfile", "-o", str(prof), os.path.join(ROOT, "cli.py"),
                        "info", str(out)], capture_output=True, text=True, timeout=PROCESS_TIMEOUT)
    assert r.returncode == 0 and prof.stat().st_size > 0, r.stderr


def test_each_command_parses_as_in_the_full_parser():
    """The parser adds only the command being run's arguments (so `bake` imports no export
    targets); each command's arguments, defaults and choices are those of the full parser."""
    import argparse

    from shbake.cli import build_parser

    def spec(parser, name):
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        return [(a.dest, tuple(a.option_strings), a.default, tuple(a.choices or ()), a.nargs)
                for a in sub.choices[name]._actions]

    full = build_parser()
    sub = next(a for a in full._actions if isinstance(a, argparse._SubParsersAction))
    for name in sub.choices:
        assert spec(build_parser(name), name) == spec(full, name), name
        assert len(spec(full, name)) > 3, name  # --variant, --threads, ... at least


def test_a_file_bake_loads_only_what_it_needs(env_exr, tmp_path):
    """`shbake bake FILE` starts no Mitsuba and imports no export targets, report renderers or
    image-diff code: its process pays for the decoder, Dr.Jit and the bake (issue 16, point 3)."""
    path, _ = env_exr
    code = ("import sys; from shbake.cli import main; "
            f"rc = main(['bake', {str(path)!r}, '-q', '-o', {str(tmp_path / 'o.json')!r}]); "
            "print(rc, sorted(m for m in ('mitsuba', 'shbake.export', 'shbake.imagediff', "
            "'shbake.compare', 'shbake.sheet', 'PIL', 'tqdm') if m in sys.modules))")
    # a process: the modules a fresh one imports (this one has imported them all)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       timeout=PROCESS_TIMEOUT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split("\n")[-2] == "0 []", r.stdout


def test_a_file_bake_starts_dr_jit_while_it_decodes(env_exr, tmp_path):
    """The first bake of a file in a process loads the backend in another thread as the pixels
    start to decode (so a new `shbake bake` process overlaps the two); an array bake does not,
    and the coefficients are the same either way."""
    path, img = env_exr
    code = ("import numpy as np, shbake, shbake.backend as b; "
            f"a = shbake.bake(np.asarray({img.tolist()!r}, np.float32)).radiance; "
            "first = b._loader; "
            f"f = shbake.bake({str(path)!r}).radiance; "
            "print(first is None, b._loader is None, np.array_equal(a, f))")
    # processes: the first bake in one that has not loaded Dr.Jit (this one has)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       timeout=PROCESS_TIMEOUT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["True", "True", "True"]  # the array bake had loaded it already
    code = ("import numpy as np, shbake, shbake.backend as b; "
            f"f = shbake.bake({str(path)!r}).radiance; "
            f"a = shbake.bake(np.asarray({img.tolist()!r}, np.float32)).radiance; "
            "print(b._loader is not None, not b._loader.is_alive(), np.array_equal(a, f))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       timeout=PROCESS_TIMEOUT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["True", "True", "True"]


def test_a_file_bake_still_names_a_missing_libllvm(env_exr, tmp_path):
    """With the backend started beside the decode, a libLLVM Dr.Jit cannot load is still one
    message and exit status 3 (raised where the projection needs the backend)."""
    path, _ = env_exr
    # a process: a backend that cannot load
    r = run_process("bake", path, "-o", tmp_path / "o.json",
                    env={"DRJIT_LIBLLVM_PATH": str(tmp_path / "libLLVM-none.so")})
    assert r.returncode == 3 and "could not load libLLVM" in r.stderr, r.stderr
    assert not (tmp_path / "o.json").exists()


def test_rotate_and_bake_with_rotation_agree(tmp_path, env_exr):
    """`shbake rotate` of a bake == `shbake bake --axis --angle` == the API's rotated()."""
    path, img = env_exr
    a, b, c = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "c.json"
    assert run_cli("bake", path, "-o", a, "--lmax", "3", "-q").returncode == 0
    r = run_cli("rotate", a, "-o", b, "--axis", "0,2,0", "--angle", "-90", "-q")  # axis normalized
    assert r.returncode == 0, r.stderr
    r = run_cli("bake", path, "-o", c, "--lmax", "3", "--axis", "0,1,0", "--angle", "-90", "-q")
    assert r.returncode == 0, r.stderr
    rb, rc = shbake.read_json(b).radiance, shbake.read_json(c).radiance
    assert np.allclose(rb, rc, atol=1e-12)
    # rolling the map by W/4 columns is the same rotation (tests/test_project.py)
    rolled = shbake.bake(np.ascontiguousarray(np.roll(img, 8, axis=1)), l_max=3).radiance
    assert np.abs(rb - rolled).max() < 1e-6 * abs(rolled[0]).max()


def test_rotate_matrix_and_euler(tmp_path, env_exr):
    path, _ = env_exr
    a, b, c = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "c.json"
    assert run_cli("bake", path, "-o", a, "-q").returncode == 0
    rz = shbake.euler_zyz_to_matrix(30, 45, 60)
    m = ",".join(repr(float(v)) for v in rz.ravel())
    assert run_cli("rotate", a, "-o", b, f"--matrix={m}", "-q").returncode == 0
    assert run_cli("rotate", a, "-o", c, "--euler-zyz", "30,45,60", "-q").returncode == 0
    assert np.allclose(shbake.read_json(b).radiance, shbake.read_json(c).radiance, atol=1e-12)
    # a matrix starting with '-' (a rotation by 180° about y)
    r = run_cli("rotate", a, "-o", b, "--matrix=-1,0,0,0,1,0,0,0,-1", "-q")
    assert r.returncode == 0, r.stderr
    r = run_cli("rotate", a, "-o", c, "--matrix", "-1,0,0,0,1,0,0,0,-1", "-q")  # without '='
    assert r.returncode == 0, r.stderr
    assert np.array_equal(shbake.read_json(b).radiance, shbake.read_json(c).radiance)


@pytest.mark.parametrize("args,pattern", [
    (["--matrix=2,0,0,0,1,0,0,0,1"], r"must be a rotation .* max \|RᵀR - I\| = 3, det = 2"),
    (["--matrix=1,0,0"], r"--matrix must be 9 comma-separated numbers"),
    (["--axis", "0,1,0"], r"--axis and --angle go together"),
    ([], r"give a rotation"),
    (["--axis", "0,0,0", "--angle", "5"], r"non-zero 3-vector"),
])
def test_rotate_errors(tmp_path, env_exr, args, pattern):
    path, _ = env_exr
    a, out = tmp_path / "a.json", tmp_path / "out.json"
    assert run_cli("bake", path, "-o", a, "-q").returncode == 0
    r = run_cli("rotate", a, "-o", out, *args)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert __import__("re").search(pattern, r.stderr) and not out.exists()


def test_rotate_rejects_malformed_json(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "shbake.sh/1", "l_max": 2, "radiance": [[1, 2, 3]]}')
    r = run_cli("rotate", bad, "-o", tmp_path / "o.json", "--euler-zyz", "1,2,3")
    assert r.returncode == 2 and "basis" in r.stderr and r.stderr.count("\n") == 1

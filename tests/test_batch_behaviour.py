"""Batches that behave: progress on a terminal (a bar, and each map's row as it finishes),
``--skip-unchanged`` (outputs left byte for byte and mtime for mtime when nothing that makes
them changed), identical re-bakes that do not touch their files, and ``--summary`` (the table
as CSV or strict JSON).  Checked against what the file system says (``os.stat``'s mtime_ns and
inode, the bytes), against the JSON files themselves, and by parsing the summaries with
``csv`` and ``json``."""

from __future__ import annotations

import contextlib
import csv
import fcntl
import io
import json
import os
import select
import struct
import subprocess
import sys
import termios
import time

import numpy as np
import pytest

import shbake
from shbake import batch, fingerprints
from tests.helpers import PROCESS_TIMEOUT, ROOT, run_cli, sun_map, write_exr


@pytest.fixture()
def maps(tmp_path, monkeypatch):
    """Three maps, named relative to the working folder (tmp_path), so that the table shows
    their names whole."""
    monkeypatch.chdir(tmp_path)
    os.mkdir("maps")
    return [write_exr(f"maps/m{k}.exr", {"RGB": sun_map(16, sun=(np.cos(k), 0.3, np.sin(k)))})
            for k in range(3)]


def _state(folder) -> dict:
    """{name: (bytes, mtime_ns, inode)} of the JSON files in ``folder``."""
    out = {}
    for n in sorted(os.listdir(folder)):
        if n.endswith(".json"):
            st = os.stat(os.path.join(folder, n))
            out[n] = (open(os.path.join(folder, n), "rb").read(), st.st_mtime_ns, st.st_ino)
    return out


def _later(path) -> None:
    """Push a file's mtime a second ahead (a rewrite now could otherwise land on the same ns
    tick on a coarse file system and be missed)."""
    st = os.stat(path)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns - 2_000_000_000))


# ----------------------------------------------------------------------------------------------
# --skip-unchanged, and identical outputs are never rewritten
# ----------------------------------------------------------------------------------------------
def test_skip_unchanged_leaves_outputs_and_says_so(maps, tmp_path):
    out = tmp_path / "out"
    r = run_cli("bake", *maps, "-o", f"{out}/", "--skip-unchanged")
    assert r.returncode == 0, r.stderr
    assert "skipped" not in r.stderr and "3 maps: 3 baked, 0 failed" in r.stdout
    for n in os.listdir(out):
        if n.endswith(".json"):
            _later(out / n)  # any rewrite from here on shows in mtime_ns
    before = _state(out)
    assert sorted(before) == ["m0.json", "m1.json", "m2.json"]

    r = run_cli("bake", *maps, "-o", f"{out}/", "--skip-unchanged")
    assert r.returncode == 0, r.stderr
    assert _state(out) == before  # same bytes, same mtime_ns, same inode
    lines = [x for x in r.stderr.splitlines() if x]
    assert lines == ["shbake: skipped 3 unchanged maps of 3 (outputs left as they were)"]
    rows = r.stdout.splitlines()
    assert [row.split()[1] for row in rows[1:4]] == ["skipped"] * 3
    assert rows[-1] == "3 maps: 0 baked, 3 skipped, 0 failed"
    # a skipped row shows the output's own figures (read back from it)
    sh = shbake.read_json(out / "m1.json")
    assert f"{sh.diagnostics.min_irradiance[1]:.4g}" in rows[2]


def test_what_makes_a_map_bake_again(maps, tmp_path):
    """Touched but the same bytes: skipped.  Content changed: baked.  One option changed:
    every map baked (and then rewritten, as its bytes differ).  With --jobs 2 too."""
    out = tmp_path / "out"
    assert run_cli("bake", *maps, "-o", f"{out}/", "--skip-unchanged", "-q").returncode == 0
    for n in ("m0.json", "m1.json", "m2.json"):
        _later(out / n)
    before = _state(out)

    os.utime(maps[0])  # touched: new mtime, same bytes
    write_exr(maps[1], {"RGB": sun_map(16, sun=(0.0, 1.0, 0.0))})  # new content
    r = run_cli("bake", *maps, "-o", f"{out}/", "--skip-unchanged", "--jobs", "2")
    assert r.returncode == 0, r.stderr
    after = _state(out)
    assert after["m0.json"] == before["m0.json"] and after["m2.json"] == before["m2.json"]
    assert after["m1.json"][0] != before["m1.json"][0]  # rebaked: the new map's coefficients
    assert after["m1.json"][1] != before["m1.json"][1]
    assert [row.split()[1] for row in r.stdout.splitlines()[1:4]] == ["skipped", "ok", "skipped"]
    assert "skipped 2 unchanged maps of 3" in r.stderr
    # what was written is what a plain bake of the new map writes
    fresh = tmp_path / "fresh.json"
    assert run_cli("bake", maps[1], "-o", fresh, "-q").returncode == 0
    assert fresh.read_bytes() == after["m1.json"][0]

    # one option that changes the output: all baked again, all rewritten
    for n in ("m0.json", "m1.json", "m2.json"):
        _later(out / n)
    before = _state(out)
    r = run_cli("bake", *maps, "-o", f"{out}/", "--skip-unchanged", "--lmax", "3", "-q")
    assert r.returncode == 0, r.stderr
    after = _state(out)
    for n in before:
        assert after[n][0] != before[n][0] and after[n][1] != before[n][1], n
        assert shbake.read_json(out / n).l_max == 3


def test_a_new_shbake_version_or_variant_bakes_again(maps, tmp_path, monkeypatch):
    """The version and the variant are in the fingerprint: another of either bakes every map
    (whose JSON then keeps its bytes, and its mtime, if they did not change after all)."""
    out = tmp_path / "out"
    assert all(o.ok for o in batch.bake_many(maps, out, skip_unchanged=True))
    assert all(o.skipped for o in batch.bake_many(maps, out, skip_unchanged=True))
    monkeypatch.setattr(fingerprints, "__version__", "999.0.0")
    again = batch.bake_many(maps, out, skip_unchanged=True)
    assert all(o.ok and not o.skipped for o in again)
    assert all(o.skipped for o in batch.bake_many(maps, out, skip_unchanged=True))  # recorded
    args = ("maps/m0.exr", "0" * 64, {"l_max": 2}, 1 << 27)
    assert fingerprints.fingerprint(*args, "llvm_ad_rgb") != fingerprints.fingerprint(
        *args, "cuda_ad_rgb")
    assert fingerprints.fingerprint(*args, "llvm_ad_rgb") == fingerprints.fingerprint(
        *args, "llvm_ad_rgb")


def test_an_output_edited_since_is_baked_again(maps, tmp_path):
    """The sidecar records each output's hash: an output changed by hand is not trusted."""
    out = tmp_path / "out"
    assert run_cli("bake", *maps, "-o", f"{out}/", "--skip-unchanged", "-q").returncode == 0
    good = (out / "m2.json").read_bytes()
    (out / "m2.json").write_text("{}")
    (out / "m0.json").unlink()
    r = run_cli("bake", *maps, "-o", f"{out}/", "--skip-unchanged")
    assert r.returncode == 0, r.stderr
    assert (out / "m2.json").read_bytes() == good and (out / "m0.json").exists()
    assert "skipped 1 unchanged map of 3" in r.stderr
    # the sidecar is strict JSON of its own format, and names only the outputs
    side = json.loads((out / fingerprints.MANIFEST).read_text())
    assert side["format"] == "shbake.fingerprints/1"
    assert sorted(side["files"]) == ["m0.json", "m1.json", "m2.json"]
    for name, entry in side["files"].items():
        assert entry["output_sha256"] == __import__("hashlib").sha256(
            (out / name).read_bytes()).hexdigest()


def test_an_identical_rebake_keeps_the_file_even_without_the_flag(maps, tmp_path):
    """Without --skip-unchanged every map is baked, but a JSON whose bytes would not change is
    not replaced (same inode and mtime_ns); no sidecar is written."""
    out = tmp_path / "out"
    assert run_cli("bake", *maps, "-o", f"{out}/", "-q").returncode == 0
    for n in ("m0.json", "m1.json", "m2.json"):
        _later(out / n)
    before = _state(out)
    write_exr(maps[2], {"RGB": sun_map(16, sun=(0.0, -1.0, 0.0))})
    assert run_cli("bake", *maps, "-o", f"{out}/", "-q").returncode == 0
    after = _state(out)
    assert after["m0.json"] == before["m0.json"] and after["m1.json"] == before["m1.json"]
    assert after["m2.json"][0] != before["m2.json"][0]
    assert sorted(os.listdir(out)) == ["m0.json", "m1.json", "m2.json"]  # no staged file left


def test_the_library_commit_keeps_identical_files(tmp_path):
    from shbake.atomic import commit, stage

    p = tmp_path / "f.txt"
    p.write_text("same")
    _later(p)
    st = os.stat(p)
    tmp = stage(p)
    open(tmp, "w").write("same")
    assert commit(tmp, p, keep_identical=True) is False and not os.path.exists(tmp)
    assert os.stat(p).st_mtime_ns == st.st_mtime_ns and os.stat(p).st_ino == st.st_ino
    tmp = stage(p)
    open(tmp, "w").write("other")
    assert commit(tmp, p, keep_identical=True) is True and p.read_text() == "other"


def test_skip_and_summary_are_for_batches(maps, tmp_path):
    r = run_cli("bake", maps[0], "-o", tmp_path / "a.json", "--skip-unchanged")
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert r.stderr == ("shbake bake: error: --skip-unchanged and --summary are for a batch "
                        "(several inputs into an output folder)\n"), r.stderr
    assert not (tmp_path / "a.json").exists()


# ----------------------------------------------------------------------------------------------
# --summary
# ----------------------------------------------------------------------------------------------
def _outcomes(tmp_path, maps):
    with open("maps/broken.exr", "wb") as fh:
        fh.write(b"not an exr")
    return [*maps, "maps/broken.exr"]


def test_summary_csv_and_json_read_back(maps, tmp_path):
    inputs = _outcomes(tmp_path, maps)
    out = tmp_path / "out"
    r = run_cli("bake", *inputs, "-o", f"{out}/", "--summary", tmp_path / "s.csv", "-q")
    assert r.returncode == 1 and "bad magic number" in r.stderr
    with open(tmp_path / "s.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["input", "output", "ok", "skipped", "error", "l_max", "layout",
                             "min_irradiance_r", "min_irradiance_g", "min_irradiance_b",
                             "truncation_rel_rmse", "lights", "seconds"]
    assert [row["input"] for row in rows] == inputs  # input order
    for row, path in zip(rows[:3], maps):
        sh = shbake.read_json(row["output"])  # the figures are the JSON's own
        d = sh.diagnostics
        assert row["ok"] == "true" and row["skipped"] == "false" and row["error"] == ""
        assert int(row["l_max"]) == sh.l_max == 2 and row["layout"] == sh.source.layout
        assert [float(row[f"min_irradiance_{c}"]) for c in "rgb"] == list(d.min_irradiance)
        assert float(row["truncation_rel_rmse"]) == d.truncation_rel_rmse
        assert int(row["lights"]) == 0 and float(row["seconds"]) >= 0
        assert row["output"] == os.path.join(str(out), os.path.basename(path)[:-4] + ".json")
    assert rows[3]["ok"] == "false" and "bad magic number" in rows[3]["error"]
    assert rows[3]["l_max"] == rows[3]["min_irradiance_g"] == ""

    # JSON, strict, after a run that skips: the skipped column says so
    r = run_cli("bake", *inputs, "-o", f"{out}/", "--skip-unchanged", "-q")
    r = run_cli("bake", *inputs, "-o", f"{out}/", "--skip-unchanged", "--summary", tmp_path / "s.json",
                "-q")
    text = (tmp_path / "s.json").read_text()
    data = json.loads(text, parse_constant=lambda c: pytest.fail(f"not strict JSON: {c}"))
    assert (data["maps"], data["baked"], data["skipped"], data["failed"]) == (4, 0, 3, 1)
    assert [row["skipped"] for row in data["rows"]] == [True, True, True, False]
    for row in data["rows"][:3]:
        d = shbake.read_json(row["output"]).diagnostics
        assert row["min_irradiance"] == list(d.min_irradiance) and row["ok"] is True
        assert row["truncation_rel_rmse"] == d.truncation_rel_rmse
    assert data["rows"][3]["min_irradiance"] is None and data["rows"][3]["ok"] is False


def test_summary_with_a_nan_figure_is_strict_json(tmp_path):
    o = batch.Outcome(path="a.exr", output="a.json", ok=True, l_max=2, layout="latlong",
                      min_irradiance=(float("nan"), 1.0, 2.0), truncation_rel_rmse=float("inf"))
    data = json.loads(batch.summary_text([o], "json"),
                      parse_constant=lambda c: pytest.fail(f"not strict JSON: {c}"))
    assert data["rows"][0]["min_irradiance"] == [None, 1.0, 2.0]
    assert data["rows"][0]["truncation_rel_rmse"] is None
    row = next(csv.DictReader(io.StringIO(batch.summary_text([o], "csv"))))
    assert row["min_irradiance_r"] == "" and row["truncation_rel_rmse"] == ""


def test_a_bad_summary_is_refused_before_any_work(maps, tmp_path):
    out = tmp_path / "out"
    for name, words in (("s.txt", "one of .csv, .json; got .txt"),
                        ("s", "one of .csv, .json; got none")):
        r = run_cli("bake", *maps, "-o", f"{out}/", "--summary", tmp_path / name)
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert f"--summary {tmp_path / name}" in r.stderr and words in r.stderr, r.stderr
        assert not out.exists() and not (tmp_path / name).exists()
    (tmp_path / "afile").write_text("x")  # a file where the summary's folder would be
    r = run_cli("bake", *maps, "-o", f"{out}/", "--summary", tmp_path / "afile" / "s.csv")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and not out.exists(), r.stderr
    r = run_cli("bake", *maps, "-o", f"{out}/", "--summary", out / "m0.json")
    assert r.returncode == 2 and "is also one of the batch's outputs" in r.stderr
    # in the output folder the batch makes, or in a missing one (made, as every output's): fine
    r = run_cli("bake", *maps, "-o", f"{out}/", "--summary", out / "batch.csv", "-q")
    assert r.returncode == 0 and (out / "batch.csv").exists()
    r = run_cli("bake", *maps, "-o", f"{out}/", "--summary", tmp_path / "new" / "s.csv", "-q")
    assert r.returncode == 0 and (tmp_path / "new" / "s.csv").exists(), r.stderr


# ----------------------------------------------------------------------------------------------
# Progress on a terminal
# ----------------------------------------------------------------------------------------------
class _Terminal(io.StringIO):
    """A stderr that says it is a terminal and notes, at each write, how many maps had been
    handed to bake_file by then."""

    def __init__(self, started):
        super().__init__()
        self.started, self.writes = started, []

    def isatty(self):
        return True

    def write(self, s):
        self.writes.append((len(self.started), s))
        return super().write(s)


@contextlib.contextmanager
def _terminal_stderr(started):
    """shbake.cli.main's stderr a :class:`_Terminal`, stdout a StringIO; the settings and
    signal handlers main() sets are put back afterwards (as tests.helpers.run_cli does)."""
    import signal

    from shbake import settings

    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    before = settings.current()
    err, out = _Terminal(started), io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            yield err, out
    finally:
        settings.put(before)
        for s, h in handlers.items():
            signal.signal(s, h)


def test_rows_stream_as_maps_finish_on_a_terminal(maps, tmp_path, monkeypatch):
    from shbake.cli import main

    started = []
    real = batch.bake_file

    def spy(path, *args, **kwargs):
        started.append(path)
        return real(path, *args, **kwargs)

    monkeypatch.setattr(batch, "bake_file", spy)
    with _terminal_stderr(started) as (err, out):
        assert main(["bake", *maps, "-o", str(tmp_path / "out") + "/"]) == 0
    # each map's row was on the terminal before the next map started
    for k, path in enumerate(maps):
        when = [n for n, s in err.writes if s.startswith(path)]
        assert when == [k + 1], (path, when)
    assert "maps:" in err.getvalue() and "map/s" in err.getvalue()  # tqdm's bar
    table = out.getvalue().splitlines()  # the record on stdout, as without a terminal
    assert [row.split()[0] for row in table[1:4]] == maps
    # quiet: nothing at all
    with _terminal_stderr(started) as (err, out):
        assert main(["bake", *maps, "-o", str(tmp_path / "out") + "/", "-q"]) == 0
    assert err.getvalue() == "" and out.getvalue() == ""


def test_no_terminal_no_progress(maps, tmp_path):
    r = run_cli("bake", *maps, "-o", f"{tmp_path / 'out'}/")
    assert r.returncode == 0 and r.stderr == ""
    assert "3 maps: 3 baked, 0 failed" in r.stdout and "map/s" not in r.stdout


def _on_a_pty(args, timeout=PROCESS_TIMEOUT):
    """Run the command line in a fresh process with stderr on a pseudo-terminal (120 columns)
    and stdout on a pipe; (returncode, what the terminal showed, stdout)."""
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))
    p = subprocess.Popen([sys.executable, os.path.join(ROOT, "cli.py"), *map(str, args)],
                         stdout=subprocess.PIPE, stderr=slave)
    os.close(slave)
    shown, deadline = b"", time.time() + timeout
    while time.time() < deadline:
        ready, _, _ = select.select([master], [], [], 0.2)
        if ready:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # the child closed the terminal
                break
            if not chunk:
                break
            shown += chunk
        elif p.poll() is not None:
            break
    out = p.communicate(timeout=timeout)[0]
    os.close(master)
    return p.returncode, shown.decode("utf-8", "replace"), out.decode()


def test_progress_with_forked_workers_on_a_real_terminal(maps, tmp_path):
    """--jobs 2 with stderr on a pty: a bar and every map's row on the terminal (in the order
    they finished), the table in input order on stdout."""
    rc, shown, out = _on_a_pty(["bake", *maps, "-o", f"{tmp_path / 'out'}/", "--jobs", "2"])
    assert rc == 0, shown
    assert "maps:" in shown and "/3 [" in shown  # the bar (its last frame may be skipped)
    rows = [line.split("\r")[-1] for line in shown.split("\r\n")]
    assert sorted(r.split()[0] for r in rows if r.startswith(tuple(maps))) == sorted(maps)
    table = out.splitlines()
    assert [row.split()[0] for row in table[1:4]] == maps and table[-1] == "3 maps: 3 baked, 0 failed"


def test_dask_keeps_skip_and_progress(maps, tmp_path):
    distributed = pytest.importorskip("distributed", reason="the shbake[dask] extra is not installed")
    out = tmp_path / "out"
    seen = []
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            first = batch.bake_many(maps, out, scheduler=client, skip_unchanged=True,
                                    progress=seen.append)
            for n in ("m0.json", "m1.json", "m2.json"):
                _later(out / n)
            before = _state(out)
            again = batch.bake_many(maps, out, scheduler=client, skip_unchanged=True,
                                    summary=tmp_path / "s.json")
    assert sorted(o.path for o in seen) == sorted(maps) and [o.path for o in first] == maps
    assert all(o.ok and not o.skipped for o in first) and all(o.skipped for o in again)
    assert _state(out) == before
    assert json.loads((tmp_path / "s.json").read_text())["skipped"] == 3

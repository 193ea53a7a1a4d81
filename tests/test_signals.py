"""SIGINT and SIGTERM to the command line (shbake.signals): exit 130, never a partial or a
destroyed output, during a long bake and during start-up.  Each test sends signals to a
``shbake`` process, so each runs one (a signal to this process would interrupt pytest)."""

import os
import signal
import subprocess
import sys
import time

import pytest

import shbake
from tests.helpers import PROCESS_TIMEOUT, ROOT, run_cli, sun_map, write_exr


@pytest.mark.slow
def test_interrupt_leaves_no_partial_file_and_keeps_the_old_one(tmp_path):
    """SIGINT and SIGTERM during a long bake: never a partial file, never a destroyed one.
    Each run ends either interrupted (exit 130, the old output untouched, no temporary files) or,
    if it won the race with the signal, complete (exit 0, complete new outputs); at least one of
    the runs must really have been interrupted."""
    env = write_exr(tmp_path / "sun.exr", {"RGB": sun_map(64)})
    out = tmp_path / "out"
    out.mkdir()
    keep = out / "env.json"
    # Warm up first (bytecode and the l_max 32 kernels), so start-up does not eat the delay.
    warm = run_cli("bake", env, "--lmax", "32", "-o", tmp_path / "warm.json", "--irradiance-map",
                   tmp_path / "warm.exr", "--size", "64x32", "-q")
    assert warm.returncode == 0, warm.stderr
    sizes = ["1024x512", "2048x1024", "4096x2048", "8192x4096"]
    start, outcomes = 0, []
    for sig in (signal.SIGINT, signal.SIGTERM):
        # A long bake: an l_max 32 irradiance map (pixels × 1089 terms), computed before either
        # output is written; grow it until the process is still running when the signal comes.
        for k in range(start, len(sizes)):
            keep.write_text("old")
            for f in out.iterdir():
                if f.name != "env.json":
                    f.unlink()
            p = subprocess.Popen([sys.executable, os.path.join(ROOT, "cli.py"), "bake", env,
                                  "--lmax", "32", "-o", str(keep), "--irradiance-map",
                                  str(out / "irr.exr"), "--size", sizes[k]],
                                 stderr=subprocess.PIPE, text=True)
            time.sleep(1.5)
            if p.poll() is None:
                start = k  # the next signal starts from here
                break
            p.communicate()
        else:
            pytest.fail("could not make a bake last 1.5 s")
        p.send_signal(sig)
        _, err = p.communicate(timeout=PROCESS_TIMEOUT)
        outcomes.append(p.returncode)
        if p.returncode == 130:
            assert keep.read_text() == "old" and sorted(os.listdir(out)) == ["env.json"], os.listdir(out)
        else:  # the bake finished just before the signal: its outputs must be whole
            assert p.returncode == 0, (sig, p.returncode, err)
            assert shbake.read_json(keep).l_max == 32 and shbake.read_exr(out / "irr.exr").header.height > 0
            assert sorted(os.listdir(out)) == ["env.json", "irr.exr"]
        if p.returncode != 130:  # it won the race: more margin for the next signal
            start = min(start + 1, len(sizes) - 1)
    assert 130 in outcomes, outcomes


def test_interrupt_during_start_up_is_clean(tmp_path):
    """A signal that arrives while the process is still importing exits 130 too, without a
    traceback and without output."""
    out = tmp_path / "o.json"
    # The signal must come once main() has started (before it, Python's own start-up and the
    # import of shbake.cli run with Python's default handlers): measured here, since a fixed
    # 0.15 s fell inside the interpreter's start on a slow day; 0.1 s later the process is
    # importing numpy, Dr.Jit and Mitsuba for the default sky, long before the bake finishes.
    starts = []
    for _ in range(3):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import shbake.cli"], check=True, cwd=ROOT,
                       timeout=PROCESS_TIMEOUT)
        starts.append(time.perf_counter() - t0)
    delay = sorted(starts)[1] + 0.1
    for sig in (signal.SIGINT, signal.SIGTERM):
        p = subprocess.Popen([sys.executable, os.path.join(ROOT, "cli.py"), "bake", "-o", str(out)],
                             stderr=subprocess.PIPE, text=True)
        time.sleep(delay)  # inside imports or the default sky, long before the bake finishes
        p.send_signal(sig)
        _, err = p.communicate(timeout=PROCESS_TIMEOUT)
        assert p.returncode == 130, (sig, p.returncode, err)
        assert "Traceback" not in err and not out.exists()

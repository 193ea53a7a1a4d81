"""Batch baking: several maps per invocation, failing files reported while the rest bake,
identical outputs whatever runs them (in process, --jobs 2, a Dask LocalCluster), and the GPU
variant, which skips cleanly without CUDA."""

import filecmp
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import shbake
from shbake.batch import bake_many
from tests.helpers import PROCESS_TIMEOUT, ROOT, run_cli, sun_map, write_exr


@pytest.fixture(scope="module")
def maps(tmp_path_factory):
    d = tmp_path_factory.mktemp("maps")
    paths = [write_exr(d / f"m{k}.exr", {"RGB": sun_map(32, sun=(np.cos(k), 0.3 + 0.1 * k, np.sin(k)))})
             for k in range(5)]
    bad = d / "broken.exr"
    bad.write_bytes(b"not an exr")
    return paths, str(bad)


def _same(dir_a, dir_b, names):
    return all(filecmp.cmp(os.path.join(dir_a, n), os.path.join(dir_b, n), shallow=False) for n in names)


def test_cli_batch_jobs_and_failures(maps, tmp_path):
    paths, bad = maps
    out1, out2 = tmp_path / "o1", tmp_path / "o2"
    r1 = run_cli("bake", *paths, bad, "-o", f"{out1}/", "--jobs", "1")
    r2 = run_cli("bake", *paths, bad, "-o", f"{out2}/", "--jobs", "2")
    for r in (r1, r2):
        assert r.returncode == 1, r.stderr  # some failed
        assert "6 maps: 5 baked, 1 failed" in r.stdout and "broken.exr" in r.stdout
        assert r.stderr.count("\n") == 1 and "bad magic number" in r.stderr
    names = [f"m{k}.json" for k in range(5)]
    assert sorted(os.listdir(out1)) == names == sorted(os.listdir(out2))
    assert _same(out1, out2, names)  # bit-identical across --jobs
    # and identical to single-map bakes
    single = tmp_path / "single.json"
    assert run_cli("bake", paths[2], "-o", single, "-q").returncode == 0
    assert filecmp.cmp(single, out1 / "m2.json", shallow=False)
    ok = run_cli("bake", *paths, "-o", f"{tmp_path}/o3/", "--jobs", "2", "-q")
    assert ok.returncode == 0 and ok.stdout == ""


@pytest.mark.slow  # spawned workers, each starting Dr.Jit
def test_spawned_workers_give_the_same_files(maps, tmp_path):
    """This process has loaded Dr.Jit, so its workers are spawned (the command line above forks
    them): both start methods must write the same bytes as the in-process bake."""
    from shbake.batch import start_method

    paths, _ = maps
    bake_many(paths, tmp_path / "one", jobs=1)  # loads Dr.Jit here
    assert start_method() == "spawn"
    bake_many(paths, tmp_path / "two", jobs=2)
    assert _same(tmp_path / "one", tmp_path / "two", [f"m{k}.json" for k in range(5)])


def test_start_method_forks_only_a_process_without_drjit_or_threads():
    code = ("import threading, sys; from shbake.batch import start_method; a = start_method(); "
            "t = threading.Thread(target=lambda: __import__('time').sleep(0.5)); t.start(); "
            "b = start_method(); t.join(); import drjit; print(a, b, start_method())")
    # a process: start_method() of one that has not loaded Dr.Jit yet (this one has)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=PROCESS_TIMEOUT)
    assert r.stdout.split() == ["fork", "spawn", "spawn"], r.stderr


@pytest.mark.slow  # 300 maps, two --jobs 2 processes
def test_interrupted_batch_leaves_the_old_set(tmp_path):
    """SIGINT/SIGTERM to a --jobs 2 batch after some maps were baked: exit 130, and the batch,
    committed as a set, leaves the folder as it was: the old JSON byte for byte, nothing new,
    no staged (temporary) file."""
    d = tmp_path / "maps"
    d.mkdir()
    img = sun_map(128)
    paths = [write_exr(d / f"m{k:03d}.exr", {"RGB": np.roll(img, k, axis=1)}) for k in range(300)]
    for sig in (signal.SIGINT, signal.SIGTERM):
        out = tmp_path / f"out{sig}"
        out.mkdir()
        (out / "m000.json").write_text("old")
        # a process: it gets the signals
        p = subprocess.Popen([sys.executable, os.path.join(ROOT, "cli.py"), "bake", *paths, "-o",
                              str(out), "--jobs", "2", "-q"], stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 60

        def baked():  # staged files that hold a bake
            return [n for n in os.listdir(out) if n.endswith(".tmp.json")
                    and os.path.getsize(out / n) > 0]
        while time.time() < deadline and len(baked()) < 3:
            time.sleep(0.02)
        assert len(baked()) >= 3
        p.send_signal(sig)
        _, err = p.communicate(timeout=PROCESS_TIMEOUT)
        assert p.returncode == 130, (sig, p.returncode, err)
        assert err.strip() == "shbake: interrupted", err
        assert os.listdir(out) == ["m000.json"] and (out / "m000.json").read_text() == "old"


def test_the_plan_of_a_bake():
    """One map or a batch is the library's decision (shbake.inputs.plan), made before any file
    is read, and its refusals name parameters; the files per map are the registry's."""
    from shbake.inputs import Plan, files_per_map, map_source, plan

    faces = [f"{n}.exr" for n in shbake.conventions.CUBE_FILES]  # none of these exists
    assert files_per_map() == 1 and files_per_map("faces") == 6 and files_per_map("hcross") == 1
    assert plan([]) == Plan(batch=False, source=None)  # the default sky
    assert plan(["a.exr"]) == Plan(batch=False, source="a.exr")
    assert plan(faces, "faces") == Plan(batch=False, source=faces)
    assert plan(["a.exr", "b.exr"], output="o/") == Plan(
        batch=True, source=("a.exr", "b.exr"), outputs=(os.path.join("o", "a.json"),
                                                        os.path.join("o", "b.json")))
    assert plan(["a.exr"], jobs=2, output="o/").batch and plan(["a.exr"], scheduler="tcp://x:1",
                                                               output="o/").batch
    refusals = {
        "layout=faces takes 6 inputs (+X -X +Y -Y +Z -Z), got 2":
            dict(inputs=faces[:2], layout="faces"),
        "layout=faces bakes one map; jobs= and scheduler= are for several maps":
            dict(inputs=faces, layout="faces", jobs=2),
        "irradiance_map= takes one input":
            dict(inputs=["a.exr", "b.exr"], output="o/", irradiance_map="e.exr"),
        "a rotation takes one input": dict(inputs=["a.exr", "b.exr"], output="o/", rotation=object()),
        "several inputs need output=OUTPUT_FOLDER": dict(inputs=["a.exr", "b.exr"]),
        "layout must be one of": dict(inputs=["a.exr"], layout="octahedral"),
    }
    for message, kwargs in refusals.items():
        with pytest.raises(shbake.UsageError, match=__import__("re").escape(message)):
            plan(**kwargs)
    assert map_source(["a.exr"], "latlong") == "a.exr"
    with pytest.raises(shbake.UsageError, match=r"^convert takes 1 input for layout=auto, got 2 "
                                                r"\(six with layout=faces\)$"):
        map_source(["a.exr", "b.exr"], what="convert")


def test_batch_usage_errors(maps, tmp_path):
    paths, _ = maps
    r = run_cli("bake", *paths[:2])
    assert r.returncode == 2 and "need -o OUTPUT_FOLDER" in r.stderr
    r = run_cli("bake", *paths[:2], "-o", f"{tmp_path}/o/", "--irradiance-map", tmp_path / "i.exr")
    assert r.returncode == 2 and "--irradiance-map takes one input" in r.stderr
    r = run_cli("bake", *paths[:2], "-o", f"{tmp_path}/o/", "--euler-zyz", "0,90,0")
    assert r.returncode == 2 and "a rotation takes one input" in r.stderr
    same = tmp_path / "dup"
    same.mkdir()
    dup = write_exr(same / "m0.exr", {"RGB": sun_map(16)})
    r = run_cli("bake", paths[0], dup, "-o", f"{tmp_path}/o4/")
    assert r.returncode == 2 and "same output name" in r.stderr


def test_dask_tasks_share_their_hosts_cores():
    """A Dask task without --threads gets its host's cores divided among the tasks that host
    runs at once (as --jobs workers share this machine's); other hosts count apart."""
    from shbake.parallel import task_threads

    slots = {"10.0.0.5": 4, "10.0.0.6": 1, "127.0.0.1": 2}
    assert task_threads(slots, "tcp://10.0.0.5:40123", cpus=16) == 4
    assert task_threads(slots, "tcp://10.0.0.6:1", cpus=16) == 16
    assert task_threads(slots, "tcp://127.0.0.1:8786", cpus=2) == 1
    assert task_threads(slots, "tcp://10.0.0.5:40123", cpus=2) == 1  # never 0
    assert task_threads({}, "inproc://x/1/2", cpus=8) == 8  # unknown host: one slot


@pytest.mark.slow  # a 2-process Dask cluster, each starting Dr.Jit
def test_dask_local_cluster_identical(maps, tmp_path):
    distributed = pytest.importorskip("distributed", reason="the shbake[dask] extra is not installed")
    paths, bad = maps
    local = bake_many(paths + [bad], tmp_path / "local", jobs=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            remote = bake_many(paths + [bad], tmp_path / "dask", scheduler=client)
            # each task took its worker's share of the host: 2 one-thread workers, all cores
            shares = client.run(lambda: shbake.settings.current().threads)
            assert set(shares.values()) == {max(1, (os.cpu_count() or 1) // 2)}, shares
            # the command line's --scheduler path, to the same cluster
            r = run_cli("bake", *paths, "-o", f"{tmp_path}/cli/", "--scheduler", cluster.scheduler_address, "-q")
    assert [o.ok for o in remote] == [o.ok for o in local] == [True] * 5 + [False]
    assert remote[-1].error == local[-1].error
    names = [f"m{k}.json" for k in range(5)]
    assert _same(tmp_path / "local", tmp_path / "dask", names)
    assert r.returncode == 0, r.stderr
    assert _same(tmp_path / "local", tmp_path / "cli", names)


@pytest.mark.slow
def test_dask_probe_grid_identical_to_local(tmp_path):
    """A probe grid traced by a 2-worker LocalCluster equals the local one bit for bit.  The
    capture settings make chunks of 32 maps of 3 batches each, so chunks straddle probes and
    the grid needs two of them: what makes results identical is that the chunks (and their
    seeds) depend on the capture settings only."""
    distributed = pytest.importorskip("distributed", reason="the shbake[dask] extra is not installed")
    from shbake.probes import bake_grid, load_grid
    from shbake.probes.distribute import chunks
    from shbake.render import SCENES

    cbox = os.path.join(SCENES, "cbox.xml")
    kw = dict(bbox=(-0.5, -0.5, -0.3, 0.5, 0.5, 0.3), res=(2, 2, 3), spp=48, batches=3, l_max=2)
    assert chunks(12 * 3, 2 * 64 * 64 * 16) == [(0, 32), (32, 4)]
    local = bake_grid(cbox, **kw)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            remote = bake_grid(cbox, scheduler=client, **kw)
            with pytest.raises(ValueError, match="with a scheduler, scene must be a path"):
                bake_grid(shbake.render.load_traced(cbox)[0], scheduler=client, **kw)
            r = run_cli("grid", cbox, "--bbox", "-0.5,-0.5,-0.3,0.5,0.5,0.3", "--res", "2,2,3",
                        "--spp", "48", "--batches", "3", "-o", tmp_path / "g.npz", "-q",
                        "--scheduler", cluster.scheduler_address)
    for g in (remote, load_grid(tmp_path / "g.npz")):
        assert np.array_equal(g.radiance, local.radiance)
        assert np.array_equal(g.std_error, local.std_error)
        assert np.array_equal(g.inside, local.inside)
        assert {k: g.meta[k] for k in local.meta} == local.meta
    assert r.returncode == 0, r.stderr


def test_cuda_variant_runs_the_same_code_where_there_is_a_gpu(tmp_path):
    import drjit as dr

    if not dr.has_backend(dr.JitBackend.CUDA):
        pytest.skip("no CUDA device: the cuda_ad_rgb path needs one (nothing else does)")
    img = sun_map(32)
    r = run_cli("bake", write_exr(tmp_path / "s.exr", {"RGB": img}), "-o", tmp_path / "g.json",
                "--variant", "cuda_ad_rgb", "-q")
    assert r.returncode == 0, r.stderr
    assert np.allclose(shbake.read_json(tmp_path / "g.json").radiance, shbake.bake(img).radiance,
                       rtol=1e-5, atol=1e-6)


def test_variant_auto_and_names():
    from shbake import backend

    assert backend.variant() in backend.VARIANTS  # auto resolved to a concrete variant
    with pytest.raises(ValueError, match=r"variant must be one of auto, llvm_ad_rgb, cuda_ad_rgb, got 'x'"):
        backend.set_variant("x")


def test_jobs_are_capped_at_inputs_and_cores(tmp_path, monkeypatch):
    """--jobs 1000 for 2 maps starts no idle workers: at most min(inputs, cores)."""
    import concurrent.futures as cf

    from tests.helpers import sun_map, write_exr

    started = []
    real = cf.ProcessPoolExecutor

    def spy(*args, **kwargs):
        started.append(kwargs.get("max_workers"))
        return real(*args, **kwargs)

    monkeypatch.setattr(cf, "ProcessPoolExecutor", spy)
    paths = [write_exr(tmp_path / f"m{k}.exr", {"RGB": sun_map(8)}) for k in range(3)]
    out = bake_many(paths, tmp_path / "out", jobs=1000)
    assert all(o.ok for o in out)
    cap = min(3, os.cpu_count() or 1)
    assert started == ([cap] if cap > 1 else [])  # one core: baked in this process

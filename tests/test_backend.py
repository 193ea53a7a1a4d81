"""The lock that serializes Dr.Jit kernels (shbake.backend.LOCK): threads using the API at
once get correct results, and every public entry point that launches kernels holds it.  (The
backend's libLLVM guard acts at process start-up: tests/test_cli.py runs it in processes.)"""

import threading

import numpy as np

import shbake


def test_four_threads_get_correct_results(rng):
    """Dr.Jit gives wrong symbolic sums when threads record kernels at once; shbake serializes."""
    maps = [rng.uniform(0, 1, (32, 64, 3)).astype(np.float32) * (k + 1) for k in range(4)]
    ref = [shbake.bake(m, l_max=4).radiance for m in maps]
    got = [[None] * 5 for _ in maps]

    def work(k):
        for r in range(5):
            got[k][r] = shbake.bake(maps[k], l_max=4).radiance

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for k in range(4):
        for r in range(5):
            assert np.array_equal(got[k][r], ref[k])


def test_kernels_run_under_the_lock(monkeypatch, rng):
    """Every public entry point that launches Dr.Jit kernels holds backend.LOCK (Dr.Jit gives
    wrong symbolic sums when threads record kernels at once).  Fails if a @serialized is lost."""
    import drjit as dr

    from shbake import backend

    seen = []
    real_eval = dr.eval

    def checked_eval(*args, **kwargs):
        seen.append(backend.LOCK._is_owned())
        return real_eval(*args, **kwargs)

    monkeypatch.setattr(dr, "eval", checked_eval)
    img = rng.uniform(0, 1, (8, 16, 3)).astype(np.float32)
    sh = shbake.bake(img, l_max=3)
    sh.irradiance_at([[0, 1, 0]])
    sh.eval([[1, 0, 0]])
    sh.rotated(shbake.axis_angle([0, 1, 0], 30))
    shbake.rotation_matrices(np.stack([np.eye(3)] * 2), 2)  # a batch: one Dr.Jit kernel
    assert len(seen) >= 5 and all(seen)

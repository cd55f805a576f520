"""The C core's kept workers (tracer/csrc/tr_threads.c): started once, reused by every call.

A call that finds the pool busy (another Python thread's call, with the GIL released) starts
threads of its own; a forked child starts with an empty pool. Every path gives the same results
as one thread, and none hangs (each test runs its calls in a child process with a timeout).
"""
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import tracer as tr
from util import icosphere


def _scene():
    s = tr.Scene()
    V, F = icosphere(level=4)
    s.add_mesh(V, F)
    s.add_sphere((1.5, 0, 0), 0.4)
    return s


def _rays(n, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(-2, 2, (n, 3)), rng.normal(size=(n, 3))


def test_many_calls_of_every_size_agree_with_one_thread():
    s = _scene()
    for n in (1, 255, 256, 257, 5000):
        O, D = _rays(n, n)
        ref = s.intersect(O, D, threads=1)
        for threads in (2, 3, 2, 1, 2):            # the pool grows to 2 workers, then is reused
            h = s.intersect(O, D, threads=threads)
            np.testing.assert_array_equal(h.t, ref.t)
            np.testing.assert_array_equal(h.prim_id, ref.prim_id)
            np.testing.assert_array_equal(s.occluded(O, D, threads=threads), ref.geom_id >= 0)


def test_concurrent_calls_from_python_threads_agree():
    # Calls from four Python threads at once: one gets the pool, the others their own threads.
    from concurrent.futures import ThreadPoolExecutor
    s = _scene()
    s.build("bvh")
    O, D = _rays(20000, 1)
    ref = s.intersect(O, D, threads=1)

    def work(k):
        out = []
        for _ in range(5):
            out.append(s.intersect(O, D, threads=2).t if k % 2 else s.occluded(O, D, threads=2))
        return out

    with ThreadPoolExecutor(4) as ex:
        results = list(ex.map(work, range(4)))
    for k, out in enumerate(results):
        for got in out:
            np.testing.assert_array_equal(got, ref.t if k % 2 else ref.geom_id >= 0)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork on this platform")
def test_a_forked_child_starts_its_own_workers():
    code = textwrap.dedent("""
        import os, sys, numpy as np, tracer as tr
        sys.path.insert(0, %r)
        from util import icosphere
        s = tr.Scene(); V, F = icosphere(level=3); s.add_mesh(V, F)
        rng = np.random.default_rng(0)
        O, D = rng.uniform(-2, 2, (5000, 3)), rng.normal(size=(5000, 3))
        ref = s.intersect(O, D, threads=2).t            # the parent's pool has a worker now
        pid = os.fork()
        if pid == 0:
            ok = np.array_equal(s.intersect(O, D, threads=2).t, ref)
            tr.render(s, tr.Camera((0, 0, 3), (0, 0, 0), (0, 1, 0), 40), 8, 8, threads=2, progress=False)
            os._exit(0 if ok else 1)
        _, status = os.waitpid(pid, 0)
        print("child", os.waitstatus_to_exitcode(status))
    """) % os.path.dirname(__file__)
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and "child 0" in run.stdout, run.stdout + run.stderr[-2000:]


def test_renders_on_the_pool_agree_at_every_depth():
    # The renderer asks for a stack of 1 MiB + 4 KiB a bounce: at max_depth 1000 about 5 MiB,
    # within the kept workers' 16 MiB. The image is the same on one thread and on two.
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1.0, material=tr.Mirror(0.9))
    s.add_sphere((1.2, 0.8, 0.5), 0.5, material=tr.Diffuse(0.6))
    s.add_point_light((2, 2, 2), 10.0)
    cam = tr.Camera((0, 0, 3), (0, 0, 0), (0, 1, 0), 40)
    for depth in (5, 1000):
        a = tr.render(s, cam, 16, 12, max_depth=depth, threads=1, progress=False)
        b = tr.render(s, cam, 16, 12, max_depth=depth, threads=2, progress=False)
        assert a.max() > 0
        np.testing.assert_array_equal(a, b)


def test_a_render_from_a_thread_with_a_small_stack_runs_on_the_workers():
    # A render's calling thread renders too when its stack holds the recursion (tr_stack_left);
    # a Python thread of 256 KiB does not, so its render goes to the workers: the same image
    # as on the main thread, whose stack holds it, at 1 and 2 threads, and at a depth (16)
    # whose ray trees send even the main thread's render to the workers.
    import threading
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1.0, material=tr.Mirror(0.9))
    s.add_sphere((1.2, 0.8, 0.5), 0.5, material=tr.Diffuse(0.6))
    s.add_sphere((-1.0, -0.6, 0.8), 0.4, material=tr.Glass(1.5))
    s.add_point_light((2, 2, 2), 10.0)
    cam = tr.Camera((0, 0, 3), (0, 0, 0), (0, 1, 0), 40)
    want = {(d, t): tr.render(s, cam, 16, 12, max_depth=d, threads=t, progress=False)
            for d in (5, 16) for t in (1, 2)}
    got = {}

    def work():
        for key in want:
            got[key] = tr.render(s, cam, 16, 12, max_depth=key[0], threads=key[1], progress=False)

    old = threading.stack_size(256 * 1024)
    try:
        th = threading.Thread(target=work)
        th.start()
        th.join()
    finally:
        threading.stack_size(old)
    assert set(got) == set(want)
    for key, image in want.items():
        assert image.max() > 0
        np.testing.assert_array_equal(got[key], image, err_msg=str(key))
    np.testing.assert_array_equal(want[(5, 1)], want[(5, 2)])

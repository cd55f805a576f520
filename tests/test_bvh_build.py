"""The BVH's parallel build (issue 15): the same tree, bit for bit, for any thread count.

The scene has more primitives than one build task takes (BVH_TASK = 65536 in accel_bvh.c), so
the top of the tree is split in chunks over the threads and the rest runs as tasks; spheres
share the leaves with triangles. The `digest` statistic hashes the tree's bytes (wide nodes and
packed leaves); the hits and the per-ray counters of the same rays must agree as well.
"""
import numpy as np
import pytest

import tracer as tr

N_SOUP = 150_000


def _scene():
    rng = np.random.default_rng(5)
    c = rng.uniform(-1, 1, (N_SOUP, 1, 3))
    V = (c + rng.normal(scale=0.02, size=(N_SOUP, 3, 3))).reshape(-1, 3)
    s = tr.Scene()
    s.add_mesh(V, np.arange(3 * N_SOUP).reshape(N_SOUP, 3))
    s.add_sphere((0.3, 0.2, 0.1), 0.05)
    s.add_sphere((-0.5, 0.4, 0.0), 0.1, tessellate=2000)
    for k in range(50):
        s.add_sphere(tuple(rng.uniform(-1, 1, 3)), 0.01)
    return s


def _build(s, bits, nthreads):
    """Stats of a fresh build on nthreads threads (more than the cores, so that several
    threads run even on a one-core machine, where Scene.build would cap them)."""
    key = ("bvh", (), bits)
    s._accels.pop(key, None)
    s._accel("bvh", bits, {}, nthreads)
    st = dict(s._accels[key][1])
    st.pop("time")
    return st


@pytest.mark.parametrize("precision, bits", [("float32", 32), ("float64", 64)])
def test_the_tree_does_not_depend_on_the_thread_count(precision, bits):
    s = _scene()
    rng = np.random.default_rng(6)
    O = rng.uniform(-1.2, 1.2, (20000, 3))
    D = rng.normal(size=(20000, 3))
    runs = []
    for nthreads in (1, 2, 5):
        st = _build(s, bits, nthreads)
        h = s.intersect(O, D, precision=precision, threads=1, stats=True)
        blocked = s.occluded(O, D, tfar=0.5, precision=precision, threads=1)
        runs.append((st, h, blocked))
    st1, h1, b1 = runs[0]
    assert st1["nodes"] > 1000 and np.isfinite(st1["digest"]) and (h1.prim_id >= 0).sum() > 1000
    for st, h, blocked in runs[1:]:
        assert st == st1
        for name in ("t", "u", "v", "prim_id", "geom_id", "nodes_visited", "cells_visited", "prims_tested"):
            np.testing.assert_array_equal(getattr(h, name), getattr(h1, name), err_msg=name)
        np.testing.assert_array_equal(blocked, b1)


def test_the_digest_tells_trees_apart():
    s = _scene()
    a = s.build("bvh", precision="float32", threads=2)
    b = s.build("bvh", precision="float32", threads=2, leaf_size=2)
    c = s.build("bvh", precision="float32", threads=1)
    assert a["digest"] == c["digest"] and a["digest"] != b["digest"]


def test_the_hits_agree_with_brute_force():
    s = _scene()
    rng = np.random.default_rng(7)
    O = rng.uniform(-1.2, 1.2, (400, 3))            # brute force: 400 x 152,000 tests
    D = rng.normal(size=(400, 3))
    for precision in ("float32", "float64"):
        s.build("bvh", precision=precision, threads=2)
        h = s.intersect(O, D, precision=precision)
        ref = s.intersect(O, D, accel="brute", precision=precision)
        np.testing.assert_array_equal(h.t, ref.t)
        assert (ref.prim_id >= 0).sum() > 200 and np.mean(h.prim_id == ref.prim_id) > 0.99   # ties aside


@pytest.mark.parametrize("threads", [0, -1, 2.0, "2", True])
def test_build_threads_must_be_a_positive_integer(threads):
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1.0)
    with pytest.raises(ValueError, match="threads"):
        s.build("bvh", threads=threads)


def test_the_c_scene_does_not_depend_on_the_thread_count():
    # The C scene marks the triangles degenerate in its precision and bounds the primitives in
    # one pass on the threads, in tasks of 65536 faces (SCENE_CHUNK in tr_scene.c). Triangles
    # degenerate in float32 only (their far vertex's y, 1e-50, rounds to 0, so the edges are
    # parallel) sit at the tasks' edges, and in a small mesh after analytic shapes: each reads
    # as its first vertex, so its far vertex (x = +-5) must not widen the float32 world box.
    from tracer import _core
    rng = np.random.default_rng(8)
    n = 2 * 65536 + 10
    V = (rng.uniform(-1, 1, (n, 1, 3)) + rng.normal(scale=0.01, size=(n, 3, 3))).reshape(-1, 3)
    for f in (0, 65535, 65536, 65537, 131071, 131072, n - 1):
        V[3 * f:3 * f + 3] = [(0, 0, 0), (1, 0, 0), (5, 1e-50, 0)]
    small = np.array([(0, 0, 0), (-1, 0, 0), (-5, -1e-50, 0), (0, 0, 0.5), (0, 0.5, 0), (0.5, 0, 0)])
    centres = rng.uniform(-1, 1, (20, 3))

    def scene():
        s = tr.Scene()
        s.add_mesh(V, np.arange(3 * n).reshape(n, 3))
        for c in centres:
            s.add_sphere(tuple(c), 0.01)
        s.add_mesh(small, [[0, 1, 2], [3, 4, 5]])
        return s

    runs = []
    for nthreads in (1, 2, 5):
        s = scene()
        lo, hi = _core.scene_bounds(s._core(32, nthreads=nthreads))
        runs.append((lo, hi, _build(s, 32, 1)["digest"]))
    assert runs[0][1][0] < 1.1 and runs[0][0][0] > -1.1, runs[0]
    assert all(r == runs[0] for r in runs[1:]), runs
    lo64, hi64 = scene().bounds()                  # float64: no triangle is degenerate
    assert hi64[0] == 5 and lo64[0] == -5

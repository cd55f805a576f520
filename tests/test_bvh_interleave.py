"""The BVH's interleaved traversals (accel_bvh_lanes.inc, bvh_intersect and bvh_occluded): on a
tree whose wide nodes and leaves take at least BVH_INTERLEAVE_BYTES (accel_bvh.c: 2 MiB, 24 MiB
on an AMD CPU), or with TR_BVH_INTERLEAVE=1, a batch of incoherent rays is traversed several
rays in turn. Each ray's traversal must stay exactly the one it has alone: the same hit (t, u,
v, ids bit for bit) and the same counters, and the same occlusion, as the ray traced by itself
(a batch of one ray always goes the one-ray-after-another way)."""
import numpy as np
import pytest

import tracer as tr
from tracer import _core


def _soup(n, rng):
    c = rng.uniform(-1, 1, (n, 1, 3))
    V = (c + rng.normal(scale=0.5 * n ** (-1 / 3), size=(n, 3, 3))).reshape(-1, 3)
    return V, np.arange(3 * n).reshape(n, 3)


@pytest.mark.parametrize("isa", _core.isas())
@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_interleaved_rays_hit_as_each_ray_alone(isa, precision, monkeypatch):
    monkeypatch.setenv("TR_ISA", isa)
    monkeypatch.setenv("TR_BVH_INTERLEAVE", "1")    # whatever this CPU's bound
    rng = np.random.default_rng(15)
    scene = tr.Scene()
    scene.add_mesh(*_soup(80_000, rng))
    st = scene.build("bvh", precision=precision)
    assert st["interleave"] == 1
    n = 600
    O = rng.uniform(-1, 1, (n, 3))
    D = rng.normal(size=(n, 3))
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    tfar = rng.uniform(0.01, 0.3, n)                      # short rays: occluded and free ones
    batch = scene.intersect(O, D, precision=precision, stats=True, threads=1)
    blocked = scene.occluded(O, D, tfar=tfar, precision=precision, threads=1)
    assert 0.2 < np.mean(batch.prim_id >= 0) < 1          # hits and misses both occur
    assert 0.1 < np.mean(blocked) < 0.9
    for i in range(n):
        assert blocked[i] == scene.occluded(O[i:i + 1], D[i:i + 1], tfar=tfar[i:i + 1], precision=precision, threads=1)[0]
        one = scene.intersect(O[i:i + 1], D[i:i + 1], precision=precision, stats=True, threads=1)
        for name in ("t", "u", "v", "prim_id", "geom_id", "nodes_visited", "cells_visited", "prims_tested"):
            got, want = getattr(batch, name)[i], getattr(one, name)[0]
            assert got == want or (np.isnan(got) and np.isnan(want)), (name, i, got, want)


def test_the_interleave_bound_and_its_switch(monkeypatch):
    # Chosen at build by the tree's size (nodes and leaves), and forced by TR_BVH_INTERLEAVE.
    rng = np.random.default_rng(16)
    scene = tr.Scene()
    scene.add_mesh(*_soup(2_000, rng))
    monkeypatch.delenv("TR_BVH_INTERLEAVE", raising=False)
    assert scene.build("bvh")["interleave"] == 0        # 0.1 MiB: under every CPU's bound
    for force in ("1", "0"):
        monkeypatch.setenv("TR_BVH_INTERLEAVE", force)
        assert scene.build("bvh")["interleave"] == int(force)

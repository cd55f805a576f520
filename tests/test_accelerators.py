"""Every accelerator in the registry agrees with brute force (the oracle).

Ties: a ray through an edge or vertex shared by several triangles hits all of them at the
same point; the accelerators may pick any of them. Where prim or geom ids differ, the test
requires the two hits to be at the same distance (relative 1e-5 in float32, 1e-12 in float64,
the rounding of two triangles' t at one point) instead of the same id.
"""
import numpy as np
import pytest

import tracer as tr
from util import axis_rays, edge_vertex_rays, icosphere, random_rays, random_scene

ACCELS = [a for a in tr.accelerators() if a != "brute"]
PRECISIONS = ["float32", "float64"]
TIE_RTOL = {"float32": 1e-5, "float64": 1e-12}


def assert_same_hits(scene, O, D, accel, precision, context, accel_params=None, **kw):
    ref = scene.intersect(O, D, accel="brute", precision=precision, **kw)
    got = scene.intersect(O, D, accel=accel, precision=precision, **kw, **(accel_params or {}))
    hit_ref, hit_got = ref.geom_id >= 0, got.geom_id >= 0
    bad = np.flatnonzero(hit_ref != hit_got)
    assert bad.size == 0, (f"{context}: {accel}/{precision} hit/miss differs from brute on "
                           f"{bad.size} rays, first indices {bad[:5].tolist()}, "
                           f"origins {O[bad[:2]].tolist()} directions {D[bad[:2]].tolist()}")
    both = hit_ref & hit_got
    same_id = (ref.geom_id == got.geom_id) & (ref.prim_id == got.prim_id)
    # Same primitive: the same test on the same ray, so the same t, u, v bit for bit.
    k = both & same_id
    for name in ("t", "u", "v"):
        np.testing.assert_array_equal(getattr(got, name)[k], getattr(ref, name)[k],
                                      err_msg=f"{context}: {accel}/{precision} {name}")
    # Different primitive: only a tie at one point is allowed.
    tie = both & ~same_id
    rel = np.abs(got.t[tie] - ref.t[tie]) / np.maximum(np.abs(ref.t[tie]), 1e-300)
    worst = np.flatnonzero(tie)[np.argsort(-rel)[:3]] if tie.any() else []
    assert np.all(rel <= TIE_RTOL[precision]), (
        f"{context}: {accel}/{precision} picks another primitive at another distance on rays "
        f"{list(worst)} (relative t gap up to {rel.max():.3g})")
    return ref, got


@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("accel", ACCELS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_scenes(accel, precision, seed):
    scene = random_scene(seed)
    O, D = random_rays(seed + 100, 3000)
    assert_same_hits(scene, O, D, accel, precision, f"seed {seed} random rays")
    O, D = axis_rays()
    assert_same_hits(scene, O, D, accel, precision, f"seed {seed} axis-parallel rays")
    # Bounded intervals: closest hit within [tnear, tfar] and any hit agree with brute force.
    O, D = random_rays(seed + 200, 2000)
    rng = np.random.default_rng(seed)
    tnear, tfar = rng.uniform(0, 1, len(O)), rng.uniform(1, 4, len(O))
    assert_same_hits(scene, O, D, accel, precision, f"seed {seed} [tnear, tfar]", tnear=tnear, tfar=tfar)
    occ_ref = scene.occluded(O, D, tnear=tnear, tfar=tfar, accel="brute", precision=precision)
    occ = scene.occluded(O, D, tnear=tnear, tfar=tfar, accel=accel, precision=precision)
    np.testing.assert_array_equal(occ, occ_ref, err_msg=f"seed {seed}: {accel} occluded")


def inside_convex(V, F, P):
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    side = np.einsum("fk,pfk->pf", n, P[:, None, :] - V[F[:, 0]][None])
    return np.all(side < 0, axis=1)


@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("accel", ["brute"] + ACCELS)
def test_edges_and_vertices_of_closed_mesh_always_hit(accel, precision):
    V, F = icosphere(level=2)
    scene = tr.Scene()
    scene.add_mesh(V, F)
    for origin in [(3.1, 2.3, 1.7), (0.0, 0.0, 4.0), (0.05, -0.1, 0.02)]:   # outside and inside
        # In float32 the vertices and rays are rounded: the rays pass within an ulp of the
        # vertices and edges, which a watertight test must still catch.
        O, D = edge_vertex_rays(V, F, origin)
        # From outside, a ray that only touches the (convex) mesh at a silhouette vertex or edge
        # may pass beside it once rounded; every ray that enters the interior just before or
        # after its target must hit.
        target = O + D
        must = inside_convex(V, F, target - 1e-6 * D) | inside_convex(V, F, target + 1e-6 * D)
        hits = scene.intersect(O, D, accel=accel, precision=precision)
        miss = np.flatnonzero((hits.geom_id < 0) & must)
        assert miss.size == 0, f"{accel}/{precision}: {miss.size} edge/vertex rays from {origin} miss"
        if accel != "brute":
            assert_same_hits(scene, O, D, accel, precision, f"edge/vertex rays from {origin}")


@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("leaf_size", [1, 3, 5, 16])
def test_bvh_leaf_sizes_and_mixed_leaves(leaf_size, precision):
    # The BVH tests a leaf's triangles 4 or 8 at a time (accel_bvh_lanes.inc) and its other
    # primitives one by one: leaves of 1..16 primitives give partly filled groups, several
    # groups per leaf and leaves that mix spheres and triangles (densely packed below), all of
    # which must find brute force's hits, t bit for bit, also on rays through edges and vertices.
    rng = np.random.default_rng(leaf_size)
    scene = random_scene(leaf_size, n_spheres=40, n_meshes=3)
    for c in rng.uniform(-1, 1, (30, 3)):
        scene.add_sphere(c, 0.05)
    O, D = random_rays(leaf_size, 3000)
    assert_same_hits(scene, O, D, "bvh", precision, f"leaf_size {leaf_size}",
                     accel_params={"leaf_size": leaf_size})
    occ_ref = scene.occluded(O, D, tfar=2.0, accel="brute", precision=precision)
    occ = scene.occluded(O, D, tfar=2.0, accel="bvh", precision=precision, leaf_size=leaf_size)
    np.testing.assert_array_equal(occ, occ_ref)
    V, F = icosphere(level=2)
    mesh = tr.Scene()
    mesh.add_mesh(V, F)
    for origin in [(0.1, 0.2, 3.0), (0.05, -0.1, 0.02)]:
        O, D = edge_vertex_rays(V, F, origin)
        assert_same_hits(mesh, O, D, "bvh", precision, f"leaf_size {leaf_size}, edge/vertex rays",
                         accel_params={"leaf_size": leaf_size})


@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("accel", ACCELS)
def test_grazing_rays(accel, precision):
    # Rays skimming a sphere's silhouette and a plane at tiny angles.
    scene = tr.Scene()
    scene.add_sphere((0, 0, 0), 1.0)
    V = np.array([[-3, -3, -1.5], [3, -3, -1.5], [3, 3, -1.5], [-3, 3, -1.5]], float)
    scene.add_mesh(V, np.array([[0, 1, 2], [0, 2, 3]]))
    rng = np.random.default_rng(7)
    n = 2000
    y = 1.0 + rng.uniform(-1e-6, 1e-6, n)
    O = np.stack([np.full(n, -5.0), y, rng.uniform(-0.1, 0.1, n)], axis=1)
    D = np.tile([1.0, 0.0, 0.0], (n, 1))
    D[:, 1] = rng.uniform(-1e-7, 1e-7, n)
    assert_same_hits(scene, O, D, accel, precision, "sphere silhouette")
    O2 = np.stack([rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), np.full(n, -1.5 + 1e-3)], axis=1)
    D2 = np.stack([np.ones(n), rng.uniform(-1, 1, n), -rng.uniform(0, 1e-3, n)], axis=1)
    assert_same_hits(scene, O2, D2, accel, precision, "plane at grazing angles")


@pytest.mark.parametrize("accel", ACCELS)
def test_rays_from_inside_closed_shapes_hit(accel):
    rng = np.random.default_rng(3)
    scene = tr.Scene()
    V, F = icosphere(level=2, radius=1.0, center=(2.0, 0, 0))
    scene.add_mesh(V, F)
    scene.add_sphere((-2.0, 0, 0), 1.0)
    for c in [(2.0, 0, 0), (-2.0, 0, 0)]:
        O = np.asarray(c) + rng.uniform(-0.5, 0.5, (2000, 3))
        D = rng.normal(size=(2000, 3))
        for precision in PRECISIONS:
            hits = scene.intersect(O, D, accel=accel, precision=precision)
            assert np.all(hits.geom_id >= 0), f"{accel}/{precision}: rays from inside {c} escaped"


@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("accel", ACCELS)
def test_negative_tnear_and_infinite_tfar(accel, precision):
    # The API allows tnear < 0: the hit interval then reaches behind the origin, and a traversal
    # that starts at the origin's cell or clips at t = 0 misses the nearest hit (brute force may
    # return t = -5.5 where such a traversal returns -3.0). tfar = inf reaches REAL_MAX.
    scene = random_scene(5)
    O, D = random_rays(305, 3000)
    rng = np.random.default_rng(5)
    for tnear in (rng.uniform(-6, 0, len(O)), -np.inf, -1e-3):
        ref, _ = assert_same_hits(scene, O, D, accel, precision, "tnear < 0, tfar = inf",
                                  tnear=tnear, tfar=np.inf)
        occ = scene.occluded(O, D, tnear=tnear, tfar=np.inf, accel=accel, precision=precision)
        np.testing.assert_array_equal(occ, ref.geom_id >= 0, err_msg=f"{accel} occluded, tnear < 0")
        if not np.isscalar(tnear):
            assert np.count_nonzero(ref.t < -1) > 100, "too few rays found their hit behind the origin"
    # A bounded interval wholly behind the origin.
    ref, _ = assert_same_hits(scene, O, D, accel, precision, "[-4, -0.5]", tnear=-4.0, tfar=-0.5)
    assert np.all(ref.t[ref.geom_id >= 0] <= -0.5)

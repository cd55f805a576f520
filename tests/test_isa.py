"""The BVH's instruction-set paths (tracer/csrc/tr_isa.c, tr_simd.h, accel_bvh_lanes.inc).

Each build picks one set: TR_ISA if set, else the widest this CPU supports. Every supported set
must give the same hits, t, u, v and ids bit for bit, and the same occlusion, as every other
(ties aside: the 4- and 8-wide trees differ, so a ray through an edge shared by two triangles
may report either). .ci/run also runs tests/test_accelerators.py under each set.
"""
import numpy as np
import pytest

import tracer as tr
from tracer import _core
from util import edge_vertex_rays, icosphere, random_rays, random_scene

ISAS = _core.isas()
PRECISIONS = ["float32", "float64"]
TIE_RTOL = {"float32": 1e-5, "float64": 1e-12}


def test_the_default_is_the_widest_supported_set(monkeypatch):
    monkeypatch.delenv("TR_ISA", raising=False)
    assert ISAS[0] == "portable" and set(ISAS) <= {"portable", "sse", "avx2", "avx512"}
    assert _core.isa() == ISAS[-1]


@pytest.mark.parametrize("isa", ISAS)
def test_tr_isa_forces_a_set_and_the_build_reports_it(isa, monkeypatch):
    monkeypatch.setenv("TR_ISA", isa)
    assert _core.isa() == isa
    scene = tr.Scene()
    V, F = icosphere(level=2)
    scene.add_mesh(V, F)
    for precision in PRECISIONS:
        st = scene.build("bvh", precision=precision)
        assert st["isa"] == ["portable", "sse", "avx2", "avx512"].index(isa)
        assert st["simd_lanes"] == (8 if isa in ("avx2", "avx512") else 4)


def test_an_unknown_tr_isa_is_a_value_error_at_build(monkeypatch):
    monkeypatch.setenv("TR_ISA", "neon")
    with pytest.raises(ValueError, match=r"TR_ISA must be one of portable, sse, avx2, avx512 .*got 'neon'"):
        _core.isa()
    scene = tr.Scene()
    scene.add_sphere((0, 0, 0), 1.0)
    with pytest.raises(ValueError, match=r"TR_ISA must be one of .*got 'neon'"):
        scene.build("bvh")
    scene.build("grid")          # the other accelerators do not read it


@pytest.mark.skipif(len(ISAS) == 4, reason="this CPU and build support every set")
def test_an_unsupported_tr_isa_is_a_value_error(monkeypatch):
    missing = next(i for i in ("portable", "sse", "avx2", "avx512") if i not in ISAS)
    monkeypatch.setenv("TR_ISA", missing)
    with pytest.raises(ValueError, match=rf"TR_ISA must be an instruction set this CPU and build support .*got '{missing}'"):
        tr.Scene().build("bvh")


def _scene_hits(make_scene, O, D, precision, isa, monkeypatch, **kw):
    monkeypatch.setenv("TR_ISA", isa)
    scene = make_scene()
    scene.build("bvh", precision=precision, **kw)
    hits = scene.intersect(O, D, accel="bvh", precision=precision, **kw)
    occ = scene.occluded(O, D, tfar=1.5, accel="bvh", precision=precision, **kw)
    return hits, occ


def _assert_same(ref, got, precision, context):
    (h0, o0), (h1, o1) = ref, got
    np.testing.assert_array_equal(h1.geom_id >= 0, h0.geom_id >= 0, err_msg=f"{context}: hit/miss")
    np.testing.assert_array_equal(o1, o0, err_msg=f"{context}: occluded")
    same = (h0.geom_id == h1.geom_id) & (h0.prim_id == h1.prim_id)
    for name in ("t", "u", "v"):
        np.testing.assert_array_equal(getattr(h1, name)[same], getattr(h0, name)[same], err_msg=f"{context}: {name}")
    tie = (h0.geom_id >= 0) & ~same
    rel = np.abs(h1.t[tie] - h0.t[tie]) / np.maximum(np.abs(h0.t[tie]), 1e-300)
    assert np.all(rel <= TIE_RTOL[precision]), f"{context}: another primitive at another distance"
    return np.count_nonzero(same & (h0.geom_id >= 0))


@pytest.mark.skipif(len(ISAS) < 2, reason="one instruction set only")
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("leaf_size", [1, 5, 8, 16])
def test_every_set_gives_the_same_hits(leaf_size, precision, monkeypatch):
    # Mixed leaves (triangles and spheres), partly filled groups, several groups per leaf.
    def mixed():
        scene = random_scene(leaf_size, n_spheres=40, n_meshes=3)
        for c in np.random.default_rng(leaf_size).uniform(-1, 1, (30, 3)):
            scene.add_sphere(c, 0.05)
        return scene
    O, D = random_rays(leaf_size, 4000)
    ref = _scene_hits(mixed, O, D, precision, ISAS[0], monkeypatch, leaf_size=leaf_size)
    for isa in ISAS[1:]:
        got = _scene_hits(mixed, O, D, precision, isa, monkeypatch, leaf_size=leaf_size)
        assert _assert_same(ref, got, precision, f"{isa} vs {ISAS[0]}, {precision}, leaf_size {leaf_size}") > 1000


@pytest.mark.skipif(len(ISAS) < 2, reason="one instruction set only")
@pytest.mark.parametrize("precision", PRECISIONS)
def test_every_set_gives_the_same_hits_on_edges_vertices_and_a_big_mesh(precision, monkeypatch):
    V, F = icosphere(level=3)

    def mesh():
        scene = tr.Scene()
        scene.add_mesh(V, F)
        return scene

    def sphere():
        scene = tr.Scene()
        scene.add_sphere((0, 0, 0), 1.0, tessellate=20000)
        return scene

    O, D = edge_vertex_rays(V, F, (0.05, -0.1, 0.02))     # from inside: through every edge
    ref = _scene_hits(mesh, O, D, precision, ISAS[0], monkeypatch)
    rng = np.random.default_rng(3)
    O2 = rng.uniform(-1, 1, (20000, 3))
    D2 = rng.normal(size=(20000, 3))
    D2 /= np.linalg.norm(D2, axis=1, keepdims=True)
    ref2 = _scene_hits(sphere, O2, D2, precision, ISAS[0], monkeypatch)
    for isa in ISAS[1:]:
        _assert_same(ref, _scene_hits(mesh, O, D, precision, isa, monkeypatch), precision, f"{isa} edges")
        _assert_same(ref2, _scene_hits(sphere, O2, D2, precision, isa, monkeypatch), precision, f"{isa} sphere")


@pytest.mark.parametrize("isa", ISAS)
@pytest.mark.parametrize("precision", PRECISIONS)
def test_indexed_leaves_give_the_packed_leaves_hits(isa, precision, monkeypatch):
    # leaves="indexed" keeps each triangle group's primitive indices and gathers the vertices
    # from the scene at the test (accel_bvh_lanes.inc, tri_group_gather): the same reals, so
    # the same hits bit for bit as the packed groups, in mixed leaves and meshes of several
    # geometries (a primitive index maps to its own geometry's vertices), on edges too.
    def mixed():
        scene = random_scene(5, n_spheres=40, n_meshes=3)
        V, F = icosphere(level=3)
        scene.add_mesh(0.5 * V + 0.2, F)
        return scene
    O, D = random_rays(5, 4000)
    V, F = icosphere(level=3)
    O2, D2 = edge_vertex_rays(0.5 * V + 0.2, F, (0.21, 0.18, 0.22))
    O, D = np.concatenate([O, O2]), np.concatenate([D, D2])
    packed = _scene_hits(mixed, O, D, precision, isa, monkeypatch, leaves="packed")
    indexed = _scene_hits(mixed, O, D, precision, isa, monkeypatch, leaves="indexed")
    (h0, o0), (h1, o1) = packed, indexed
    np.testing.assert_array_equal(o1, o0)
    for name in ("t", "u", "v", "prim_id", "geom_id", "ng"):
        np.testing.assert_array_equal(getattr(h1, name), getattr(h0, name), err_msg=name)
    assert np.count_nonzero(packed[0].geom_id >= 0) > 2000
    scene = mixed()
    st = {k: scene.build("bvh", precision=precision, leaves=k) for k in ("packed", "indexed")}
    assert (st["packed"]["indexed_leaves"], st["indexed"]["indexed_leaves"]) == (0, 1)
    assert st["indexed"]["inner_nodes"] == st["packed"]["inner_nodes"]
    assert st["indexed"]["memory"] < 0.5 * st["packed"]["memory"], st


@pytest.mark.parametrize("isa", ISAS)
def test_the_memory_stats_count_what_the_bvh_keeps(isa, monkeypatch):
    # Nodes (32 bytes per lane, float boxes in both precisions) allocated at the size used,
    # plus leaves of triangle groups (9 coordinates and an index per triangle, one header per
    # group): about 42 bytes per triangle in float32, 78 in float64, nodes included.
    monkeypatch.setenv("TR_ISA", isa)
    scene = tr.Scene()
    scene.add_sphere((0, 0, 0), 1.0, tessellate=20000)
    n = len(scene.mesh(0)[1])
    for precision, per_triangle in (("float32", 9 * 4 + 4), ("float64", 9 * 8 + 4)):
        st = scene.build("bvh", precision=precision)
        nodes = st["inner_nodes"] * st["simd_lanes"] * 32
        assert nodes + n * per_triangle <= st["memory"] <= nodes + 1.25 * n * (per_triangle + 8), st
        assert st["memory"] < st["build_memory"] < st["memory"] + n * 100, st


@pytest.mark.parametrize("isa", ISAS)
@pytest.mark.parametrize("precision", PRECISIONS)
def test_empty_lanes_reject_rays_on_the_float_limit(isa, precision, monkeypatch):
    # An empty lane's box is lo = +inf, hi = -inf, with no mask of its own (its child is 0,
    # the root: visited, it would loop). Rays whose origin lies on +-FLT_MAX with a zero
    # direction component there (1/d infinite, the slab products at their limits) must visit
    # no empty lane, and find what brute force finds.
    monkeypatch.setenv("TR_ISA", isa)
    fmax = float(np.finfo(np.float32).max)
    scene = tr.Scene()
    V, F = icosphere(level=1)                    # 80 triangles: a root with empty lanes
    scene.add_mesh(V, F)
    scene.add_sphere((fmax * 0.5, 0, 0), 1.0)
    O = np.array([(0, fmax, 0), (0, -fmax, 0), (-5, 0, fmax), (fmax, 0.1, 0.1), (-fmax, 0.1, 0.1), (-5, 0.1, 0.2)])
    D = np.array([(1, 0, 0), (1, 0, 0), (1, 0, 0), (-1, 0, 0), (1, 0, 0), (1, 0, 0)], float)
    h = scene.intersect(O, D, precision=precision, stats=True)
    ref = scene.intersect(O, D, accel="brute", precision=precision)
    np.testing.assert_array_equal(h.prim_id, ref.prim_id)
    np.testing.assert_array_equal(h.geom_id, ref.geom_id)
    np.testing.assert_array_equal(h.t, ref.t)
    assert (h.geom_id[-1], h.geom_id[0]) == (0, -1) and h.nodes_visited.max() < 40
    np.testing.assert_array_equal(scene.occluded(O, D, precision=precision), ref.geom_id >= 0)

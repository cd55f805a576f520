"""How a scene stores its meshes (issue 15, memory): one read-only copy in Python, which the C
scenes of both precisions read in place (tr_scene.c), and per-primitive boxes only during
builds."""
import copy
import json
import os
import pickle
import subprocess
import sys

import numpy as np
import pytest

import tracer as tr


def _quad(z, x0=0.0):
    V = np.array([[x0, 0, z], [x0 + 1, 0, z], [x0 + 1, 1, z], [x0, 1, z]], float)
    return V, np.array([[0, 1, 2], [0, 2, 3]])


def test_mesh_arrays_are_one_read_only_copy():
    V, F = _quad(0.0)
    s = tr.Scene()
    s.add_mesh(V, F, smooth=True)
    g = s.geometries[0]
    for a in (g.vertices, g.faces, g.normals):
        assert not a.flags.writeable
        with pytest.raises(ValueError):
            a.flags.writeable = True          # a view of a read-only array stays read-only
        with pytest.raises(ValueError):
            a[0] = 0
    assert not np.shares_memory(g.vertices, V) and not np.shares_memory(g.faces, F)
    V[:] = 100.0                              # the caller's arrays: changing them changes nothing
    hit = s.intersect([[0.5, 0.25, 1.0]], [[0, 0, -1.0]], precision="float32")
    assert hit.geom_id[0] == 0 and hit.t[0] == 1.0


@pytest.mark.parametrize("clone", [pickle.loads, copy.deepcopy], ids=["pickle", "deepcopy"])
def test_a_copied_scene_keeps_its_arrays_read_only(clone):
    s = tr.Scene()
    s.add_mesh(*_quad(0.0), smooth=True)
    c = clone(pickle.dumps(s)) if clone is pickle.loads else clone(s)
    g = c.geometries[0]
    assert not (g.vertices.flags.writeable or g.faces.flags.writeable or g.normals.flags.writeable)
    h = c.intersect([[0.5, 0.25, 1.0]], [[0, 0, -1.0]])
    assert h.geom_id[0] == 0 and h.t[0] == 1.0


@pytest.mark.parametrize("nquads", [2, 12], ids=["few geometries (searched)", "many (per-primitive ids)"])
@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_geometry_and_primitive_ids_with_empty_meshes_between(nquads, precision):
    """Primitives are numbered geometry by geometry; meshes of no faces take no numbers. The C
    scene finds a primitive's geometry by search up to 8 geometries, by table beyond."""
    s = tr.Scene()
    empty = (np.zeros((3, 3)), np.zeros((0, 3), int))
    expect = []
    s.add_mesh(*empty)
    for q in range(nquads):
        gid = s.add_mesh(*_quad(0.0, x0=2.0 * q))
        s.add_mesh(*empty)
        expect.append(gid)
    sid = s.add_sphere((-3, 0.5, 0), 0.5)
    s.add_mesh(*empty)
    O = np.array([[2.0 * q + x, y, 1.0] for q in range(nquads) for x, y in ((0.7, 0.2), (0.2, 0.7))]
                 + [[-3, 0.5, 2.0]])
    D = np.tile([0, 0, -1.0], (len(O), 1))
    for accel in ("bvh", "brute", "grid", "octree"):
        h = s.intersect(O, D, accel=accel, precision=precision)
        assert h.geom_id.tolist() == [g for g in expect for _ in range(2)] + [sid], accel
        assert h.prim_id.tolist() == [0, 1] * nquads + [0], accel
        assert np.all(h.t[:-1] == 1.0) and h.t[-1] == 1.5, accel
        np.testing.assert_array_equal(h.ng[:-1], np.tile([0, 0, 1.0], (2 * nquads, 1)))


def test_prim_bounds_are_made_on_demand():
    s = tr.Scene()
    s.add_mesh(*_quad(2.0))
    s.add_sphere((0, 0, 0), 1.0)
    for precision in ("float32", "float64"):
        b = s.prim_bounds(precision)
        np.testing.assert_array_equal(b[0], [[0, 0, 2], [1, 1, 2]])
        assert np.all(b[2][0] <= -1) and np.all(b[2][1] >= 1)     # conservative
        np.testing.assert_allclose(b[2], [[-1, -1, -1], [1, 1, 1]], rtol=1e-5)


SCRIPT = r"""
import ctypes, json, sys
import numpy as np
import tracer as tr

def rss():
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmRSS:"))

precision = sys.argv[1]
src = tr.Scene()
src.add_sphere((0, 0, 0), 1.0, tessellate=400000)
V, F = src.mesh(0)
del src
s = tr.Scene()
s.add_mesh(V, F)
ctypes.CDLL(None).malloc_trim(0)
before = rss()
s._core(32 if precision == "float32" else 64)
core = rss() - before
st = s.build("bvh", precision=precision)
print(json.dumps({"core": core, "kept": rss() - before, "memory": st["memory"], "triangles": len(F)}))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self")
@pytest.mark.skipif("libasan" in os.environ.get("LD_PRELOAD", ""), reason="ASan's allocator")
@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_the_c_scene_copies_no_mesh_and_keeps_no_boxes(precision):
    """The C scene of a 400k-triangle mesh adds under 1 byte per triangle (it was 85 in float32,
    145 in float64: a copy of the faces, 9 reals, a box, kind, geometry and offset per
    triangle), and after the build only the BVH itself stays (the boxes made for the build are
    freed and handed back)."""
    run = subprocess.run([sys.executable, "-c", SCRIPT, precision], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    m = json.loads(run.stdout)
    assert m["core"] < 1.0 * m["triangles"], m
    assert m["kept"] < m["memory"] + 4 * m["triangles"] + 4 * 2**20, m


def _sphere_mesh(n=3000):
    m = tr.Scene()
    m.add_sphere((0, 0, 0), 1.0, tessellate=n)
    return m.mesh(0)


def test_a_float32_mesh_is_kept_in_float32_and_traced_as_its_float64_twin():
    """Vertices given as float32 stay float32 (half the bytes; issue 15: a float32 query needs
    no float64 copy of the mesh). Both C scenes read them exactly, so every accelerator gives
    the very hits of the same vertices given in float64, in both precisions, packed and
    indexed BVH leaves included; smooth normals are computed in float64 as before."""
    V, F = _sphere_mesh()
    V32 = (V * 1.7 + 0.3).astype(np.float32)
    s32, s64 = tr.Scene(), tr.Scene()
    s32.add_mesh(V32, F, smooth=True)
    s64.add_mesh(V32.astype(np.float64), F, smooth=True)
    g32, g64 = s32.geometries[0], s64.geometries[0]
    assert g32.vertices.dtype == np.float32 and g64.vertices.dtype == np.float64
    assert g32.normals.dtype == np.float64
    np.testing.assert_array_equal(g32.normals, g64.normals)
    assert not np.shares_memory(g32.vertices, V32) and not g32.vertices.flags.writeable
    rng = np.random.default_rng(3)
    O = rng.uniform(-3, 3, (3000, 3))
    D = rng.normal(size=(3000, 3))
    configs = [("bvh", {"leaves": "packed"}), ("bvh", {"leaves": "indexed"}), ("brute", {}),
               ("octree", {}), ("grid", {}), ("quadrant", {})]
    for precision in ("float32", "float64"):
        for accel, kw in configs:
            a = s32.intersect(O, D, accel=accel, precision=precision, **kw)
            b = s64.intersect(O, D, accel=accel, precision=precision, **kw)
            assert (a.prim_id >= 0).sum() > 300
            for name in ("t", "u", "v", "prim_id", "geom_id", "ng"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=f"{accel} {precision} {name}")
            np.testing.assert_array_equal(s32.occluded(O, D, tfar=2.0, accel=accel, precision=precision, **kw),
                                          s64.occluded(O, D, tfar=2.0, accel=accel, precision=precision, **kw))
    np.testing.assert_array_equal(s32.bounds()[0], s64.bounds()[0])
    cam = tr.Camera((0, 0, 6), (0, 0, 0), (0, 1, 0), 40)
    s32.add_point_light((3, 4, 5), 50)
    s64.add_point_light((3, 4, 5), 50)
    np.testing.assert_array_equal(tr.render(s32, cam, 32, 24, progress=False, precision="float32"),
                                  tr.render(s64, cam, 32, 24, progress=False, precision="float32"))


def test_other_vertex_types_are_kept_in_float64():
    V, F = _quad(0.0)
    for dtype in (np.float16, np.int64, np.float64):
        s = tr.Scene()
        s.add_mesh(V.astype(dtype), F)
        assert s.geometries[0].vertices.dtype == np.float64
    s = tr.Scene()
    s.add_mesh(V.tolist(), F)
    assert s.geometries[0].vertices.dtype == np.float64
    bad = V.astype(np.float32)
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        tr.Scene().add_mesh(bad, F)
    with pytest.raises(ValueError, match="shape"):
        tr.Scene().add_mesh(np.zeros((4, 2), np.float32), F)

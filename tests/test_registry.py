"""The accelerator registry: its checks at import, Python-built trees (tr.register_accelerator,
tr.Tree) and their agreement with brute force, and the public primitive bounds."""
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import tracer as tr
from test_accelerators import PRECISIONS, assert_same_hits
from util import axis_rays, edge_vertex_rays, icosphere, median_split_tree, random_rays, random_scene

PY_BVH = "py_median_bvh"


@pytest.fixture(scope="module")
def py_bvh():
    if PY_BVH not in tr.accelerators():
        tr.register_accelerator(PY_BVH, median_split_tree, params={"leaf_size": (4, 1, 64)},
                                doc="median-split BVH2 built in numpy (tests/util.py)")
    return PY_BVH


# ---- the registry's own checks ---------------------------------------------------------------
@pytest.mark.parametrize("case, message", [
    ("unterminated", "'unterminated': its parameter table has no TR_PARAM_END within 16 entries"),
    ("duplicate_param", "'twice': parameter 1 ('size') appears twice"),
    ("bad_default", "'baddefault': parameter 0 ('size') has a default outside [lo, hi]"),
    ("duplicate", "accelerator 'dup' is listed twice (entries 0 and 1)"),
    ("taken", "accelerator 'bvh' is already registered"),
    ("precisions_differ", "entry 1 differs between float32 (baddefault) and float64 (end)"),
    ("too_many_counters", "'counters': more than TR_MAX_EXTRA_COUNTERS extra counters"),
])
def test_bad_builtin_tables_are_caught_by_the_import_time_checks(case, message):
    # The same check (tr_registry_check_lists) runs on the real lists when tracer._core is
    # imported, where a failure is an ImportError with this message.
    got = tr._core._registry_check(case)
    assert got is not None and message in got, got


def test_the_builtin_tables_pass_and_list_ranges():
    assert tr.accelerators()[:5] == ["brute", "quadrant", "octree", "grid", "bvh"]
    p = tr.accelerator_params("bvh")
    assert p["leaf_size"]["range"] == (1, 255) and p["leaf_size"]["default"] == 8
    assert tr.accelerator_params("octree")["stop_rule"]["range"] is None
    assert tr.accelerator_params("octree")["stop_rule"]["choices"] == "exact|paper"


def test_a_forgotten_registry_line_fails_the_build(tmp_path):
    # An accelerator table no registry line names is an unused static: -Werror=unused-const-variable.
    import shutil
    from pathlib import Path
    if shutil.which("gcc") is None:
        pytest.skip("no gcc")
    src = Path(__file__).resolve().parent.parent / "tracer" / "csrc"
    work = tmp_path / "csrc"
    shutil.copytree(src, work)
    reg = work / "tr_registry.c"
    reg.write_text(reg.read_text().replace("    &TR_SUF(tr_accel_grid).info,\n", ""))
    run = subprocess.run(["gcc", "-std=c11", "-O1", "-Wall", "-Werror=unused-const-variable",
                          f"-I{work}", f"-I{src.parent / 'include'}", "-c", str(work / "tr_double.c"),
                          "-o", str(tmp_path / "x.o")], capture_output=True, text=True, timeout=300)
    assert run.returncode != 0 and "tr_accel_grid_f64" in run.stderr, run.stderr[-2000:]


@pytest.mark.parametrize("name, params, message", [
    ("bvh", None, "tr.register_accelerator: accelerator 'bvh' is already registered (built-in)"),
    ("no such accelerator", None, "is not a valid name"),
    ("ok_name", {"k": "text"}, "the default must be a number"),
    ("ok_name", {"k": (5, 0, 4)}, "parameter 0 ('k') has a default outside [lo, hi]"),
    ("ok_name", {"k": ("c", ["a", "b"])}, "the default among the choices"),
])
def test_register_accelerator_refuses_bad_names_and_params(name, params, message):
    with pytest.raises(ValueError) as e:
        tr.register_accelerator(name, median_split_tree, params=params)
    assert message in str(e.value)
    assert "ok_name" not in tr.accelerators()


def test_a_python_name_registered_twice_is_refused(py_bvh):
    with pytest.raises(ValueError, match=rf"'{py_bvh}' is already registered \(Python, tr.register_accelerator\)"):
        tr.register_accelerator(py_bvh, median_split_tree)


# ---- a Python-built BVH2 against brute force ---------------------------------------------------
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("seed", [0, 1])
def test_python_bvh_agrees_with_brute_force(py_bvh, precision, seed):
    scene = random_scene(seed)
    O, D = random_rays(seed + 100, 3000)
    _, got = assert_same_hits(scene, O, D, py_bvh, precision, "random rays", stats=True)
    assert np.all(got.prims_tested >= 0) and np.all(got.nodes_visited >= 0)
    assert got.prims_tested.mean() < scene.intersect(O, D, accel="brute", stats=True).prims_tested.mean()
    O, D = axis_rays()
    assert_same_hits(scene, O, D, py_bvh, precision, "axis-parallel rays", stats=True)
    O, D = random_rays(seed + 200, 2000)
    rng = np.random.default_rng(seed)
    tnear, tfar = rng.uniform(-3, 1, len(O)), rng.uniform(1, 4, len(O))
    assert_same_hits(scene, O, D, py_bvh, precision, "[tnear, tfar]", tnear=tnear, tfar=tfar)
    occ_ref = scene.occluded(O, D, tnear=tnear, tfar=tfar, accel="brute", precision=precision)
    occ = scene.occluded(O, D, tnear=tnear, tfar=tfar, accel=py_bvh, precision=precision)
    np.testing.assert_array_equal(occ, occ_ref)
    for leaf_size in (1, 7):
        assert_same_hits(scene, O, D, py_bvh, precision, f"leaf_size {leaf_size}",
                         accel_params={"leaf_size": leaf_size}, tnear=-np.inf)


@pytest.mark.parametrize("precision", PRECISIONS)
def test_python_bvh_edges_vertices_and_unbounded(py_bvh, precision):
    V, F = icosphere(level=2)
    scene = tr.Scene()
    scene.add_mesh(V, F)
    for origin in [(3.1, 2.3, 1.7), (0.05, -0.1, 0.02)]:
        O, D = edge_vertex_rays(V, F, origin)
        assert_same_hits(scene, O, D, py_bvh, precision, f"edge/vertex rays from {origin}")
    # A sphere at 1e300 is unbounded in float32 (inf bounds): tested for every ray.
    scene.add_sphere((1e300, 0, 0), 1e299)
    O, D = random_rays(5, 500)
    assert_same_hits(scene, O, D, py_bvh, precision, "with a huge sphere")
    D[:50] = (1.0, 0.0, 0.0)
    assert_same_hits(scene, O, D, py_bvh, precision, "towards the huge sphere")


def test_python_bvh_everywhere(py_bvh):
    scene = random_scene(3)
    scene.add_point_light((2, 4, 3), intensity=30)
    stats = scene.build(py_bvh, leaf_size=2)
    assert stats["nodes"] >= 1 and stats["leaves"] >= 1 and stats["time"] > 0
    with pytest.raises(ValueError, match=r"leaf_size must be an integer in \[1, 64\]"):
        scene.build(py_bvh, leaf_size=0)
    cam = tr.Camera((0, 1, 5), (0, 0, 0), (0, 1, 0), 40)
    a = tr.render(scene, cam, 32, 24, accel=py_bvh, precision="float32")
    b = tr.render(scene, cam, 32, 24, accel="brute", precision="float32")
    np.testing.assert_array_equal(a, b)
    O, D = random_rays(13, 3000)
    one = scene.intersect(O, D, accel=py_bvh, threads=1, stats=True)
    two = scene.intersect(O, D, accel=py_bvh, threads=2, stats=True)
    for name in ("t", "geom_id", "prim_id", "u", "v", "ng", "nodes_visited", "prims_tested"):
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name), err_msg=name)
    empty = tr.Scene()
    assert np.all(empty.intersect(np.zeros((3, 3)), np.ones((3, 3)), accel=py_bvh).geom_id == -1)


def test_build_gets_the_bounds_and_params_the_core_sees(py_bvh):
    seen = {}

    def build(bounds, params):
        seen["bounds"], seen["params"] = bounds, params
        return median_split_tree(bounds, {"leaf_size": 4})
    if "spy_tree" not in tr.accelerators():
        tr.register_accelerator("spy_tree", build, params={"mode": ("fast", ["fast", "slow"]), "k": 2.5})
    scene = tr.Scene()
    scene.add_sphere((1e300, 0, 0), 1e299)
    scene.add_sphere((0, 0, 0), 1.0)
    scene.intersect(np.zeros((1, 3)), np.ones((1, 3)), accel="spy_tree", precision="float32", mode="slow")
    assert seen["params"] == {"mode": "slow", "k": 2.5}
    assert seen["bounds"].shape == (2, 2, 3) and seen["bounds"].dtype == np.float64
    np.testing.assert_array_equal(seen["bounds"], scene.prim_bounds("float32"))
    assert not np.all(np.isfinite(seen["bounds"][0]))            # inf/NaN in float32
    assert np.all(np.isfinite(scene.prim_bounds("float64")))
    np.testing.assert_allclose(scene.prim_centroids("float64")[1], 0, atol=1e-6)


# ---- bad trees ----------------------------------------------------------------------------------
def _two_leaf_tree():
    """A valid tree over the two primitives of _two_sphere_scene: root 0, leaves 1 and 2."""
    lo = np.array([[-3, -1, -1], [-3, -1, -1], [1, -1, -1]], float)
    hi = np.array([[3, 1, 1], [-1, 1, 1], [3, 1, 1]], float)
    return dict(lo=lo, hi=hi, first=np.array([1, 0, 1]), count=np.array([0, 1, 1]), prims=np.array([0, 1]))


BAD_TREES = {
    "out-of-range index": ({"prims": [0, 5]}, "leaf node 2 holds primitive index 5, outside [0, 2)"),
    "unreachable primitive": ({"prims": [0, 0], "lo": [[-3, -1, -1], [-3, -1, -1], [-3, -1, -1]],
                               "hi": [[3, 1, 1], [-1, 1, 1], [-1, 1, 1]]},
                              "primitive 1 is in no leaf reachable from node 0"),
    "child box outside its parent": ({"hi": [[3, 1, 1], [-1, 1, 1], [4, 1, 1]]},
                                     "node 0: the box of its child 2 is outside its box"),
    "leaf box without its primitive": ({"lo": [[-3, -1, -1], [-3, -1, -1], [2.5, -1, -1]]},
                                       "leaf node 2: its box does not hold primitive 1"),
    "child before its parent": ({"first": [1, 0, 1], "count": [0, 0, 1]},
                                "inner node 1 has children 0 and 1: they must be after it"),
    "prims slice outside the array": ({"first": [1, 0, 2]}, "leaf node 2 lists prims[2:+1], outside"),
    "negative count": ({"count": [0, -1, 1]}, "node 1 has count -1 < 0"),
    "NaN box": ({"lo": [[-3, -1, -1], [np.nan, -1, -1], [1, -1, -1]]}, "node 1 has a box with lo > hi or NaN"),
}


def test_bad_trees_are_refused_naming_the_node():
    # In a subprocess: a tree the checks let through could crash the traversal.
    code = textwrap.dedent(f"""
        import numpy as np, tracer as tr
        from test_registry import _two_leaf_tree, BAD_TREES
        state = {{}}
        def build(bounds, params):
            return tr.Tree(**state["tree"])
        tr.register_accelerator("bad_tree", build)
        scene = tr.Scene()
        scene.add_sphere((-2, 0, 0), 1.0)
        scene.add_sphere((2, 0, 0), 1.0)
        state["tree"] = _two_leaf_tree()
        hits = scene.intersect([[-2, 0, 5], [2, 0, 5]], [[0, 0, -1], [0, 0, -1]], accel="bad_tree")
        assert hits.prim_id.tolist() == [0, 0] and hits.geom_id.tolist() == [0, 1], hits.geom_id
        for case, (change, message) in BAD_TREES.items():
            state["tree"] = {{**_two_leaf_tree(), **{{k: np.array(v) for k, v in change.items()}}}}
            scene._changed()
            try:
                scene.intersect(np.zeros((1, 3)), np.ones((1, 3)), accel="bad_tree")
            except ValueError as e:
                assert message in str(e), (case, str(e))
            else:
                raise AssertionError(case + ": accepted")
        print("ok")
    """)
    from pathlib import Path
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent),
                                                          os.environ.get("PYTHONPATH", "")])}
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert run.returncode == 0 and run.stdout.strip() == "ok", run.stderr[-3000:]


def test_tree_shapes_are_checked_in_python():
    with pytest.raises(ValueError, match=r"Tree lo must have shape \(M, 3\)"):
        tr.Tree(np.zeros((2, 2)), np.zeros((2, 3)), [0, 0], [1, 1], [0])
    with pytest.raises(ValueError, match="Tree count has 1 nodes, lo has 2"):
        tr.Tree(np.zeros((2, 3)), np.zeros((2, 3)), [0, 0], [1], [0])
    with pytest.raises(ValueError, match="Tree prims must be integers"):
        tr.Tree(np.zeros((1, 3)), np.zeros((1, 3)), [0], [1], [0.5])


def test_accelerators_report_their_own_counters():
    # The octree's max_siblings is its own counter (tr_accel_info.counters), not a generic one.
    scene = random_scene(2, n_spheres=40)
    O, D = random_rays(12, 2000)
    oct_hits = scene.intersect(O, D, accel="octree", stats=True, max_objects=1)
    assert list(oct_hits.counters) == ["max_siblings"]
    ms = oct_hits.counters["max_siblings"]
    assert ms.dtype == np.int64 and ms.shape == (len(O),) and 0 <= ms.min() and ms.max() <= 4
    assert np.count_nonzero(ms >= 2) > 0
    np.testing.assert_array_equal(oct_hits.max_siblings, ms)
    bvh_hits = scene.intersect(O, D, accel="bvh", stats=True)
    assert bvh_hits.counters == {} and np.all(bvh_hits.max_siblings == 0)
    assert scene.intersect(O, D, accel="octree").counters is None
    assert scene.intersect(O, D, accel="octree").max_siblings is None


@pytest.mark.slow
@pytest.mark.parametrize("file, old, new, message", [
    ("accel_grid.c", '{ "grid", "uniform grid', '{ "bvh", "uniform grid',
     "built-in registry: accelerator 'bvh' is listed twice (entries 3 and 4)"),
    ("accel_grid.c", "    TR_PARAM_END\n", '    { "resolution", TR_PARAM_INT, 0, 0, 1024, NULL, "" },\n    TR_PARAM_END\n',
     "accelerator 'grid': parameter 1 ('resolution') appears twice"),
])
def test_a_bad_builtin_table_is_an_import_error(tmp_path, file, old, new, message):
    # The core built with one bad table: importing it raises ImportError naming the table.
    import shutil
    import sysconfig
    from pathlib import Path
    if shutil.which("gcc") is None:
        pytest.skip("no gcc")
    root = Path(__file__).resolve().parent.parent
    pkg = tmp_path / "tracer"
    shutil.copytree(root / "tracer", pkg, ignore=shutil.ignore_patterns("*.so", "__pycache__"))
    src = pkg / "csrc" / file
    text = src.read_text()
    assert old in text
    src.write_text(text.replace(old, new, 1))
    sources = [str(pkg / "csrc" / f) for f in ("binding.c", "tr_float.c", "tr_double.c", "tr_threads.c", "tr_params.c", "tr_isa.c")]
    so = pkg / f"_core{sysconfig.get_config_var('EXT_SUFFIX')}"
    run = subprocess.run(["gcc", "-std=c11", "-O0", "-shared", "-fPIC", f"-I{pkg / 'csrc'}", f"-I{pkg / 'include'}",
                          f"-I{sysconfig.get_paths()['include']}", *sources, "-o", str(so), "-lpthread", "-lm"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    run = subprocess.run([sys.executable, "-P", "-c", "import tracer"], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(tmp_path)})
    assert run.returncode == 1, (run.returncode, run.stderr[-2000:])
    assert "ImportError: tracer._core: " + message in run.stderr, run.stderr[-2000:]

"""The paper's schemes (quadrant, section 2.1; octree, section 2.2) and the uniform grid: what
the generic agreement tests (test_accelerators.py) cannot see.

- The quadrant path finder: the printed table against an exact rational traversal
  (experiments/quadrant_table.py), and the C path finder against the same traversal, read
  back through the counters (quadrant k holds 2^k marker objects, so prims_tested spells out
  the set of quadrants tested).
- stop_rule="paper" does what the paper says, including returning a farther object than brute
  force when an object straddles two cells; "exact" never does.
- The octree survives thousands of coincident objects with bounded depth and memory.
- Agreement with brute force on a scene built around the cell boundaries, with rays on the
  boundaries, for every parameter set that changes the structure, in both precisions.
- Mailboxing: no primitive is tested twice for one ray.
- The octree probe: more than three sibling octants are crossed (the paper says at most three).

Tolerances: where two different primitives are returned, they must be at the same distance
(relative 1e-5 in float32, 1e-12 in float64: two triangles' t at one shared point); the same
primitive must give the same t bit for bit (the same test on the same ray).
"""
from __future__ import annotations

import importlib.util
import pathlib
import sys
import time
from fractions import Fraction as Fr

import numpy as np
import pytest

import tracer as tr
from tracer.sceneio import load_scene

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from util import grid_plane, icosphere  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
PRECISIONS = ["float32", "float64"]
TIE_RTOL = {"float32": 1e-5, "float64": 1e-12}


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


QT = _load("quadrant_table", ROOT / "experiments" / "quadrant_table.py")


def assert_agrees_with_brute(scene, O, D, precision, context, accel, _ref=None, **params):
    ref, occ_ref = _ref or (scene.intersect(O, D, accel="brute", precision=precision),
                            scene.occluded(O, D, accel="brute", precision=precision))
    got = scene.intersect(O, D, accel=accel, precision=precision, **params)
    where = f"{context}: {accel} {params} {precision}"
    bad = np.flatnonzero((ref.geom_id >= 0) != (got.geom_id >= 0))
    assert bad.size == 0, (f"{where}: hit/miss differs on {bad.size} rays, e.g. ray {bad[:3].tolist()} "
                           f"o={O[bad[:1]].tolist()} d={D[bad[:1]].tolist()}")
    both = ref.geom_id >= 0
    same = both & (ref.geom_id == got.geom_id) & (ref.prim_id == got.prim_id)
    np.testing.assert_array_equal(got.t[same], ref.t[same], err_msg=f"{where}: t of the same primitive")
    tie = both & ~same
    rel = np.abs(got.t[tie] - ref.t[tie]) / np.abs(ref.t[tie])
    assert np.all(rel <= TIE_RTOL[precision]), (
        f"{where}: another primitive at another distance on rays {np.flatnonzero(tie)[rel > TIE_RTOL[precision]][:5]}")
    occ = scene.occluded(O, D, accel=accel, precision=precision, **params)
    np.testing.assert_array_equal(occ, occ_ref, err_msg=f"{where}: occluded")


# ---- quadrant path finder --------------------------------------------------------------------
def test_printed_table_never_loses_a_quadrant_where_it_answers():
    rays, variants, counts, examples, reasons = QT.compare_all(n_random=500, seed=3)
    for v in variants:
        assert counts[v]["missing quadrant"] == 0 and counts[v]["wrong order"] == 0, (v, examples[v])
    # Read with t, q as crossings ahead of the ray, wherever the printed table answers, its
    # answer is the exact traversal (or adds a quadrant the ray touches at one corner point).
    for pre in ("= 0", "< 0"):
        c = counts[("ray", pre)]
        assert c["extra quadrant"] == 0, examples[("ray", pre)].get("extra quadrant")
        assert c["exact"] + c["extra, touched at a point"] + c["no answer"] == len(rays)
        # It leaves open exactly the rays parallel to NS or WE (and, with the pre-test read as
        # "< 0", the rays with no in-plane component).
        assert all("parallel" in why or "no in-plane" in why for why in reasons[("ray", pre)]), reasons
        assert (not any("no in-plane" in w for w in reasons[("ray", pre)])) == (pre == "= 0")
    # The completed table of accel_quadrant.c answers every ray and never errs.
    c = counts["completed"]
    assert c["exact"] + c["extra, touched at a point"] == len(rays), c


def test_four_derived_tables_are_mirror_images():
    # Quadrant 3 is quadrant 0 mirrored in both axes: N and W, t -> 1 - t, q -> 1 - q.
    t3 = QT.derived_table(3)
    assert "if v.N < 0" in t3 and "if v.W < 0" in t3
    assert "if t < 1:  Quadrants = {3, 2}" in t3
    assert "if 0 <= q < 0.5:  Quadrants = {3, 2, 0}" in t3
    assert "if t = q = 0.5:  Quadrants = {3, 0}" in t3


def _clip_to_square(o, d):
    """Exact entry point of the 2-D ray into the closed unit square, or None."""
    s_in, s_out = Fr(0), None
    for k in range(2):
        if d[k] == 0:
            if not 0 <= o[k] <= 1:
                return None
            continue
        a, b = (0 - o[k]) / d[k], (1 - o[k]) / d[k]
        a, b = min(a, b), max(a, b)
        s_in = max(s_in, a)
        s_out = b if s_out is None else min(s_out, b)
    if s_out is not None and s_in > s_out:
        return None
    return (o[0] + s_in * d[0], o[1] + s_in * d[1]), s_in == s_out


def _marker_scene():
    """Area [0, 1]^2 in the xy plane; quadrant k holds 2^k tiny spheres off the ray plane z = 0."""
    s = tr.Scene()
    r = 1e-3
    corners = {0: (r, r), 1: (1 - r, r), 2: (r, 1 - r), 3: (1 - r, 1 - r)}
    for k, (x, y) in corners.items():
        for j in range(2 ** k):
            s.add_sphere((x, y, 1.0 if j % 2 == 0 else -1.0), r)
    return s


@pytest.mark.parametrize("precision", PRECISIONS)
def test_c_path_finder_matches_exact_traversal(precision):
    scene = _marker_scene()
    rays = QT.ray_set(300, seed=5)
    rng = np.random.default_rng(5)
    den = 1 << 10
    for _ in range(400):       # origins outside the area too
        o = (Fr(int(rng.integers(-den, 2 * den)), den), Fr(int(rng.integers(-den, 2 * den)), den))
        d = (Fr(int(rng.integers(-den, den + 1)), den), Fr(int(rng.integers(-den, den + 1)), den))
        rays.append((o, d))
    O = np.array([[float(o[0]), float(o[1]), 0.0] for o, d in rays])
    D = np.array([[float(d[0]), float(d[1]), 0.0] if d != (0, 0) else [0.0, 0.0, 1.0] for o, d in rays])
    h = scene.intersect(O, D, accel="quadrant", precision=precision, stats=True)
    # Without hits both stop rules walk the same path.
    hp = scene.intersect(O, D, accel="quadrant", precision=precision, stats=True, stop_rule="paper")
    miss = h.geom_id < 0
    np.testing.assert_array_equal(hp.prims_tested[miss], h.prims_tested[miss])
    checked = strict = 0
    for i, (o, d) in enumerate(rays):
        if not miss[i]:                           # a marker was hit: the walk may stop early
            continue
        tested = {k for k in range(4) if h.prims_tested[i] >> k & 1}
        assert h.cells_visited[i] == len(tested), f"ray {i}: a quadrant tested twice"
        clip = _clip_to_square(o, d)
        if clip is None:
            assert not tested, f"ray {i} {o} {d} misses the area but tested {tested}"
            continue
        entry, grazing = clip
        path, touched = QT.exact_path(entry, d)
        along_line = any(d[k] == 0 and entry[k] == QT.HALF for k in range(2))
        msg = (f"{precision} ray {i}: o={o} d={d}: C tested {sorted(tested)}, exact {path}, "
               f"touched {sorted(touched)}")
        # Never a quadrant the ray does not touch; every quadrant it crosses (on a line, or
        # grazing a corner, either side is right); exactly the crossed ones when nothing is
        # only touched.
        assert tested <= touched, msg
        if not along_line and not grazing:
            assert set(path) <= tested, msg
            if touched == set(path):
                assert tested == set(path), msg
                strict += 1
        checked += 1
    assert checked > 2500 and strict > 1500, (checked, strict)


# ---- stop rules --------------------------------------------------------------------------------
def _straddle_scene():
    """A ray along +x at y = 0.5, z = 0 from x = 0.2. Sphere A's bounds reach into the first
    cell (x < 1) but the ray meets it only in the second, at x = 1.1; small sphere B lies in the
    second cell only, at x = 1.01. Markers fix the area to about [0, 2]^2."""
    s = tr.Scene()
    for c in [(0, 0, 1), (0, 0, -1), (2, 2, 1), (2, 2, -1)]:
        s.add_sphere(c, 0.01)
    a = s.add_sphere((1.35, 0.5, 0.6), 0.65)
    b = s.add_sphere((1.03, 0.5, 0.0), 0.02)
    return s, a, b, np.array([[0.2, 0.5, 0.0]]), np.array([[1.0, 0.0, 0.0]])


PAPER_CASES = [("quadrant", {}), ("octree", {"max_objects": 1}),
               ("octree", {"max_objects": 1, "traversal": "parametric"})]


@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("accel,params", PAPER_CASES)
def test_paper_rule_returns_the_farther_object_of_a_straddling_pair(accel, params, precision):
    s, a, b, O, D = _straddle_scene()
    ref = s.intersect(O, D, accel="brute", precision=precision)
    assert ref.geom_id[0] == b
    exact = s.intersect(O, D, accel=accel, precision=precision, stats=True, stop_rule="exact", **params)
    paper = s.intersect(O, D, accel=accel, precision=precision, stats=True, stop_rule="paper", **params)
    assert exact.geom_id[0] == b and exact.t[0] == ref.t[0]
    # The paper stops in the first cell with any hit: A, hit beyond that cell, farther than B.
    assert paper.geom_id[0] == a, f"{accel}: paper rule returned {paper.geom_id[0]}"
    assert paper.t[0] > ref.t[0] + 0.05
    assert paper.cells_visited[0] < exact.cells_visited[0]
    # Occlusion is the same under both rules (any hit is a hit).
    assert s.occluded(O, D, accel=accel, precision=precision, stop_rule="paper", **params)[0]


@pytest.mark.parametrize("accel,params", PAPER_CASES)
def test_paper_rule_stops_at_the_first_cell_with_a_hit(accel, params):
    # Two small spheres in different cells along one ray: both rules find the nearer; the
    # paper rule tests only the first cell's objects.
    s = tr.Scene()
    for c in [(0, 0, 1), (0, 0, -1), (2, 2, 1), (2, 2, -1)]:
        s.add_sphere(c, 0.01)
    near = s.add_sphere((0.5, 0.5, 0.0), 0.1)
    s.add_sphere((1.5, 0.5, 0.0), 0.1)
    O, D = np.array([[0.05, 0.5, 0.0]]), np.array([[1.0, 0.0, 0.0]])
    paper = s.intersect(O, D, accel=accel, stats=True, stop_rule="paper", **params)
    assert paper.geom_id[0] == near and paper.t[0] == pytest.approx(0.35, abs=1e-12)


@pytest.mark.parametrize("accel,params", PAPER_CASES)
def test_paper_rule_on_random_scenes_finds_a_hit_never_a_nearer_one(accel, params):
    rng = np.random.default_rng(11)
    s = tr.Scene()
    for _ in range(60):
        s.add_sphere(rng.uniform(-1, 1, 3), rng.uniform(0.05, 0.4))
    O = rng.uniform(-3, 3, (3000, 3))
    D = rng.normal(size=(3000, 3))
    ref = s.intersect(O, D, accel="brute")
    paper = s.intersect(O, D, accel=accel, stop_rule="paper", **params)
    np.testing.assert_array_equal(paper.geom_id >= 0, ref.geom_id >= 0)
    hit = ref.geom_id >= 0
    assert np.all(paper.t[hit] >= ref.t[hit])
    same = hit & (paper.geom_id == ref.geom_id)
    np.testing.assert_array_equal(paper.t[same], ref.t[same])
    assert same.sum() < hit.sum(), "expected the paper's rule to return a farther object somewhere"


# ---- coincident objects -----------------------------------------------------------------------
def _coincident(kind, n=3000):
    s = tr.Scene()
    rng = np.random.default_rng(2)
    if kind == "spheres":                     # all overlap every child of the root
        for _ in range(n):
            s.add_sphere((0.1, 0.2, 0.3), 1.0)
    elif kind == "tiny":                      # all in one child, at every depth
        for _ in range(n):
            s.add_sphere((0.1, 0.2, 0.3), 1e-4)
        s.add_sphere((-3, -3, -3), 0.1)
        s.add_sphere((3, 3, 3), 0.1)
    elif kind == "mixed":                     # coincident spheres and scattered small ones
        for _ in range(n):
            s.add_sphere((0.1, 0.2, 0.3), 1.0)
        for _ in range(300):
            s.add_sphere(rng.uniform(-3, 3, 3), 0.05)
    else:                                     # the same triangle, through the root's centre
        V = np.array([[-1.0, -1.0, 0.2], [1.0, -0.5, -0.1], [0.0, 1.0, 0.0]])
        s.add_mesh(np.tile(V, (n, 1)), np.arange(3 * n).reshape(n, 3))
        s.add_sphere((2, 2, 2), 0.1)
    return s


@pytest.mark.parametrize("kind", ["spheres", "tiny", "mixed", "triangles"])
def test_octree_with_thousands_of_coincident_objects(kind):
    s = _coincident(kind)
    n = sum(1 if g.kind == "sphere" else len(g.faces) for g in s.geometries)
    t0 = time.perf_counter()
    st = s.build("octree", max_objects=8, max_depth=10)
    assert time.perf_counter() - t0 < 2.0, "build took more than 2 s"
    assert st["max_depth"] <= 10
    assert st["refs"] <= 32 * n + 4096                 # the reference budget
    assert st["memory"] <= st["nodes"] * 64 + 4 * st["refs"]
    assert st["memory"] < 16 * 2 ** 20
    if kind == "tiny":                                  # a chain of zooms down to max_depth
        assert st["max_depth"] == 10 and st["nodes"] <= 1 + 8 * 10
    rng = np.random.default_rng(4)
    O = rng.uniform(-4, 4, (1000, 3))
    D = rng.normal(size=(1000, 3))
    ref = s.intersect(O, D, accel="brute")
    for accel, params in [("octree", {}), ("octree", {"traversal": "parametric"}), ("grid", {}),
                          ("quadrant", {})]:
        t0 = time.perf_counter()
        got = s.intersect(O, D, accel=accel, **params)
        assert time.perf_counter() - t0 < 2.0, f"{accel} took more than 2 s"
        # Leaf lists keep primitive order, so even ties between coincident objects resolve as
        # brute force resolves them: the lowest index.
        np.testing.assert_array_equal(got.geom_id, ref.geom_id, err_msg=f"{kind} {accel} {params}")
        np.testing.assert_array_equal(got.prim_id, ref.prim_id, err_msg=f"{kind} {accel} {params}")
        np.testing.assert_array_equal(got.t, ref.t, err_msg=f"{kind} {accel} {params}")


# ---- agreement on the cell boundaries -------------------------------------------------------
def _boundary_scene():
    """World box [-2, 2]^3 (so the octree's and the quadrants' mid-planes are the coordinate
    planes); objects centred on the mid-planes and on level-1 cell corners, a mesh lying in
    the plane x = 0, a closed mesh through the centre, long thin triangles across all cells."""
    s = tr.Scene()
    rng = np.random.default_rng(8)
    for c in [(0, 0, 0), (1, 0, 0), (0, -1, 0), (0, 0, 1), (1, 1, 1), (-1, -1, 1), (1.5, -1.5, 0.5),
              (-2 + 0.3, 2 - 0.3, -2 + 0.3)]:
        s.add_sphere(c, 0.3)
    V, F = icosphere(level=2, radius=0.9, center=(0.0, 0.0, 0.0))
    s.add_mesh(V, F)
    V, F = grid_plane(n=4, size=2.0)                    # in z = 0 ...
    s.add_mesh(V[:, [2, 0, 1]] + [0.0, 0.5, 0.5], F)    # ... moved into the plane x = 0
    V, F = grid_plane(n=3, size=3.0, jitter=0.2, rng=rng)
    s.add_mesh(V + [0.0, 0.0, -1.0], F)                 # a jittered sheet across z = -1
    long = np.array([[-2.0, -2.0, -2.0], [2.0, 2.0, 2.0], [2.0, -1.9, 1.8],
                     [-2.0, 2.0, 0.1], [2.0, -2.0, -0.1], [0.1, 0.1, 2.0]])
    s.add_mesh(long, np.array([[0, 1, 2], [3, 4, 5]]))
    lo, hi = s.bounds()
    assert np.allclose(lo, -2) and np.allclose(hi, 2)
    return s


def _boundary_rays(rng):
    O, D = [], []
    lattice = np.array([-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0])
    axes = np.eye(3)
    # Axis-parallel rays with +0.0 and -0.0 components through lattice points (cell faces,
    # edges and corners), from outside and from the lattice points themselves.
    for axis in range(3):
        for sign in (1.0, -1.0):
            for zero in (0.0, -0.0):
                d = np.full(3, zero)
                d[axis] = sign
                for a in lattice:
                    for b in lattice:
                        o = np.zeros(3)
                        o[(axis + 1) % 3], o[(axis + 2) % 3] = a, b
                        for start in (-3.0 * sign, 0.0, 1.0):
                            o2 = o.copy()
                            o2[axis] = start
                            O.append(o2)
                            D.append(d)
    # Rays starting on lattice points (corners, edges, faces of cells) in random directions.
    P = np.stack(np.meshgrid(lattice, lattice, lattice, indexing="ij"), -1).reshape(-1, 3)
    for p in P:
        for d in rng.normal(size=(2, 3)):
            O.append(p)
            D.append(d)
    # Rays through the centre exactly, and along the diagonals.
    for o in rng.uniform(-3, 3, (200, 3)):
        O.append(o)
        D.append(-o)
    for s in [(1, 1, 1), (-1, 1, 1), (1, -1, 1), (1, 1, -1)]:
        s = np.array(s, float)
        O.append(-3 * s)
        D.append(s)
    # Rays along the mid-planes: one component of origin and direction exactly 0 (or -0).
    for axis in range(3):
        for zero in (0.0, -0.0):
            o = rng.uniform(-3, 3, (100, 3))
            d = rng.normal(size=(100, 3))
            o[:, axis] = 0.0
            d[:, axis] = zero
            O.extend(o)
            D.extend(d)
    # Random rays from outside towards the scene, and from inside.
    o = rng.normal(size=(600, 3))
    o = 5 * o / np.linalg.norm(o, axis=1, keepdims=True)
    O.extend(o)
    D.extend(rng.uniform(-2, 2, (600, 3)) - o)
    O.extend(rng.uniform(-2, 2, (600, 3)))
    D.extend(rng.normal(size=(600, 3)))
    return np.array(O), np.array(D)


def _screen(eye, forward, up=(0.0, 1.0, 0.0)):
    """The quadrant scheme's plane="screen" parameters for a camera at eye."""
    out = {"plane": "screen"}
    for name, vec in (("eye", eye), ("forward", forward), ("up", up)):
        out.update({f"{name}_{c}": float(x) for c, x in zip("xyz", vec)})
    return out


SCREENS = [_screen((0.0, 0.0, 5.0), (0.0, 0.0, -1.0)), _screen((0.3, -0.2, 0.1), (1.0, 0.5, -0.2)),
           _screen((4.0, 3.0, -2.0), (-4.0, -3.0, 2.0), (0.0, 0.0, 1.0))]
CONFIGS = ([("quadrant", {"plane": p}) for p in ("xy", "yz", "zx")]
           + [("quadrant", p) for p in SCREENS]
           + [("octree", {"traversal": t, "max_objects": m, "max_depth": d})
              for t in ("graph", "parametric") for m, d in [(1, 6), (4, 3), (8, 10)]]
           + [("grid", {"resolution": r}) for r in (0, 1, 3, 8)])


@pytest.mark.parametrize("precision", PRECISIONS)
def test_agreement_with_brute_force_on_cell_boundaries(precision):
    s = _boundary_scene()
    O, D = _boundary_rays(np.random.default_rng(9))
    ref = (s.intersect(O, D, accel="brute", precision=precision),
           s.occluded(O, D, accel="brute", precision=precision))
    for accel, params in CONFIGS:
        assert_agrees_with_brute(s, O, D, precision, "boundary scene", accel, _ref=ref, **params)


@pytest.mark.parametrize("precision", PRECISIONS)
def test_agreement_far_from_the_origin_and_with_bounded_intervals(precision):
    # The same scene moved far away and scaled: the padding and margins are scale-aware.
    rng = np.random.default_rng(10)
    s = tr.Scene()
    off, scale = np.array([1e4, -3e3, 2e4]), 10.0
    for _ in range(40):
        s.add_sphere(off + scale * rng.uniform(-1, 1, 3), scale * rng.uniform(0.05, 0.3))
    V, F = icosphere(level=2, radius=0.7 * scale, center=off)
    s.add_mesh(V, F)
    o = rng.normal(size=(1500, 3))
    O = off + 3 * scale * o / np.linalg.norm(o, axis=1, keepdims=True)
    D = off + scale * rng.uniform(-1, 1, (1500, 3)) - O
    tnear, tfar = rng.uniform(0, 0.5, 1500), rng.uniform(0.5, 2, 1500)
    for accel, params in [("quadrant", {}), ("quadrant", _screen(off + [0, 0, 3 * scale], (0, 0, -1))),
                          ("octree", {"max_objects": 2}),
                          ("octree", {"max_objects": 2, "traversal": "parametric"}), ("grid", {})]:
        assert_agrees_with_brute(s, O, D, precision, "far scene", accel, **params)
        ref = s.intersect(O, D, accel="brute", precision=precision, tnear=tnear, tfar=tfar)
        got = s.intersect(O, D, accel=accel, precision=precision, tnear=tnear, tfar=tfar, **params)
        np.testing.assert_array_equal(got.geom_id, ref.geom_id, err_msg=f"{accel} [tnear, tfar]")
        occ = s.occluded(O, D, tnear=tnear, tfar=tfar, accel=accel, precision=precision, **params)
        np.testing.assert_array_equal(occ, s.occluded(O, D, tnear=tnear, tfar=tfar, accel="brute",
                                                      precision=precision))


@pytest.mark.parametrize("precision", PRECISIONS)
def test_screen_plane_camera_rays_each_stay_in_one_wedge(precision):
    # Rays from the eye itself (the camera's rays), toward random points of a scene of spheres and
    # triangles: each lies on both planes through the eye, so it tests one wedge only, and the
    # closest hits are brute force's.
    rng = np.random.default_rng(21)
    s = tr.Scene()
    for _ in range(60):
        s.add_sphere(rng.uniform(-1, 1, 3), rng.uniform(0.03, 0.2))
    s.add_mesh(rng.uniform(-1, 1, (90, 3)), np.arange(90).reshape(30, 3))
    eye = np.array([0.2, 0.4, 4.0])
    params = _screen(eye, (0.0, 0.0, -1.0))
    D = rng.uniform(-1.2, 1.2, (3000, 3)) - eye
    O = np.repeat(eye[None, :], len(D), axis=0)
    assert_agrees_with_brute(s, O, D, precision, "camera rays", "quadrant", **params)
    h = s.intersect(O, D, accel="quadrant", precision=precision, stats=True, **params)
    assert h.cells_visited.max() == 1, np.bincount(h.cells_visited)


def test_screen_plane_needs_a_camera_frame():
    s = tr.Scene()
    s.add_sphere((0.0, 0.0, 0.0), 1.0)
    with pytest.raises(ValueError, match="forward_x..z"):
        s.build("quadrant", **_screen((0.0, 0.0, 5.0), (0.0, 1.0, 0.0), (0.0, 2.0, 0.0)))


# ---- mailboxing and counters ------------------------------------------------------------------
@pytest.mark.parametrize("accel,params", [("quadrant", {}), ("octree", {"max_objects": 1, "max_depth": 6}),
                                          ("octree", {"max_objects": 1, "traversal": "parametric"}),
                                          ("grid", {"resolution": 24})])
def test_no_primitive_is_tested_twice_for_one_ray(accel, params):
    # 150 large triangles, each in most cells; plus small spheres that make the tree split.
    rng = np.random.default_rng(12)
    s = tr.Scene()
    V = rng.uniform(-2, 2, (450, 3))
    s.add_mesh(V, np.arange(450).reshape(150, 3))
    for _ in range(100):
        s.add_sphere(rng.uniform(-2, 2, 3), 0.02)
    O = rng.uniform(-3, 3, (2000, 3))
    D = rng.normal(size=(2000, 3))
    h = s.intersect(O, D, accel=accel, stats=True, **params)
    assert h.prims_tested.max() <= 250, f"{accel}: some primitive tested twice"
    assert h.cells_visited.max() > 1
    assert_agrees_with_brute(s, O, D, "float64", "big triangles", accel, **params)


@pytest.mark.parametrize("resolution", [4, 6, 12])
def test_the_mailbox_grows_without_losing_a_primitive(resolution):
    # tr_cells.c's mailbox (the grid's and the octree's) starts at 64 slots and grows by 4x
    # when half full, to 1024. 400 equal spheres lie in every cell, so a ray's first cell tests
    # all 400 (the table grows twice) and every later cell must find them all recorded: exactly
    # 400 tests for every ray, however many cells it crosses (a primitive lost when the table
    # grew would be tested again).
    s = tr.Scene()
    for _ in range(400):
        s.add_sphere((0.1, 0.2, 0.3), 1.5)
    rng = np.random.default_rng(15)
    O = np.array([0.1, 0.2, 0.3]) + rng.uniform(-0.5, 0.5, (2000, 3))
    D = rng.normal(size=(2000, 3))
    h = s.intersect(O, D, accel="grid", resolution=resolution, stats=True)
    assert np.all(h.prims_tested == 400), np.unique(h.prims_tested)
    assert h.cells_visited.max() >= 3 and np.all(h.geom_id >= 0)
    assert_agrees_with_brute(s, O, D, "float64", "400 equal spheres", "grid", resolution=resolution)


def test_octree_probe_finds_four_siblings_crossed():
    # "At most three octants are crossed" (paper 2.2): a line crosses each of the three
    # mid-planes at most once, so up to four children of one parent.
    rng = np.random.default_rng(13)
    s = tr.Scene()
    for _ in range(300):
        s.add_sphere(rng.uniform(-1, 1, 3), 0.05)
    stats = [s.build("octree", traversal=t, probe_rays=3000) for t in ("graph", "parametric")]
    for st in stats:
        assert st["probe_max_siblings"] == 4
        assert st["probe_rays_4_siblings"] > 0
        assert st["probe_mean_leaves"] > 1
    for key in ("probe_max_siblings", "probe_rays_4_siblings", "probe_mean_leaves", "probe_max_leaves"):
        assert stats[0][key] == stats[1][key], key
    # Counters: a hitting ray enters at least one leaf and one node.
    h = s.intersect(rng.uniform(-2, 2, (500, 3)), rng.normal(size=(500, 3)), accel="octree", stats=True)
    assert np.all(h.cells_visited[h.geom_id >= 0] >= 1)
    assert np.all(h.nodes_visited >= h.cells_visited)


# ---- grid resolution ----------------------------------------------------------------------------
def test_grid_resolution_heuristic_and_parameter():
    rng = np.random.default_rng(14)
    s = tr.Scene()
    # 1000 small triangles filling [-4, 4] x [-1, 1] x [-1, 1] (longest axis x).
    C = rng.uniform([-4, -1, -1], [4, 1, 1], (1000, 1, 3))
    V = np.clip(C + rng.uniform(-0.05, 0.05, (1000, 3, 3)), [-4, -1, -1], [4, 1, 1]).reshape(-1, 3)
    V[:2] = [[-4, -1, -1], [4, 1, 1]]
    s.add_mesh(V, np.arange(3000).reshape(1000, 3))
    st = s.build("grid")
    assert st["resolution_x"] == 30                          # 3 * 1000^(1/3)
    assert st["resolution_y"] == st["resolution_z"] == 8     # 30 * 2 / 8, rounded
    # Objects that fill every cell: the heuristic halves the resolution while the references
    # would exceed 64 N + 65536 (an explicit resolution is kept).
    big = tr.Scene()
    for _ in range(2000):
        big.add_sphere((0, 0, 0), 1.0)
    st = big.build("grid")
    assert st["refs"] <= 64 * 2000 + 65536 and st["resolution_x"] < 3 * 2000 ** (1 / 3)
    assert big.build("grid", resolution=8)["refs"] == 2000 * 8 ** 3
    st = s.build("grid", resolution=5)
    assert (st["resolution_x"], st["resolution_y"], st["resolution_z"]) == (5, 1, 1)
    with pytest.raises(ValueError, match="resolution"):
        s.build("grid", resolution=1024)
    with pytest.raises(ValueError, match="stop_rule"):
        s.build("octree", stop_rule="nearest")
    with pytest.raises(ValueError, match="valid: stop_rule, plane"):
        s.build("quadrant", max_objects=3)


def test_empty_and_unbounded_scenes():
    s = tr.Scene()
    s.add_sphere((1e300, 0, 0), 1e300)       # infinite bounds in float32: kept out of the cells
    s.add_sphere((0, 0, 0), 1.0)
    O, D = np.array([[0, 0, -5.0], [0, 5.0, 0]]), np.array([[0, 0, 1.0], [0, -1.0, 0]])
    for precision in PRECISIONS:
        ref = s.intersect(O, D, accel="brute", precision=precision)
        for accel in ("quadrant", "octree", "grid"):
            got = s.intersect(O, D, accel=accel, precision=precision)
            np.testing.assert_array_equal(got.geom_id, ref.geom_id, err_msg=f"{accel} {precision}")
            np.testing.assert_array_equal(got.t, ref.t)


def test_render_takes_the_octree_max_depth_in_accel_params():
    # tr.render's own max_depth is the ray-tree depth; the octree's goes in accel_params.
    scene, camera, _ = load_scene(pathlib.Path(__file__).resolve().parents[1]
                                     / "experiments" / "scenes" / "room.toml")
    kw = dict(spp=1, max_depth=2, accel="octree", threads=1)
    shallow, deep = {}, {}
    a = tr.render(scene, camera, 24, 18, stats=shallow, accel_params={"max_depth": 1}, **kw)
    b = tr.render(scene, camera, 24, 18, stats=deep, accel_params={"max_depth": 8}, **kw)
    np.testing.assert_array_equal(a, b)          # the exact stop rule: the same hits
    assert shallow["prims_tested"] > deep["prims_tested"], "octree max_depth was not passed on"
    with pytest.raises(ValueError, match="max_objects.*given twice"):
        tr.render(scene, camera, 4, 3, accel="octree", max_objects=4, accel_params={"max_objects": 2})

"""Property tests of the Python API (issue 7), with hypothesis.

1. Never a crash: random arrays (NaN, inf, huge, tiny, subnormal, -0.0), random shapes and
   dtypes and layouts, random intervals, accelerator parameters and cameras go through
   intersect, occluded, spawn, build and render in a child process; a ValueError is an
   allowed answer, anything else (an exception of another type, a signal, a hang) fails.
2. Invariants on valid input, in process: a hit's t lies in [tnear, tfar]; misses have
   t = inf and ids -1; hit points lie on the surface they report; occluded agrees with
   intersect; every accelerator agrees with brute force; the dtype and memory layout of the
   input arrays do not change the answer.
3. Scale extremes (issue 11): scaling the scene by any power of two its precision holds changes
   no hit; rays spawned on slivers of aspect ratio up to 1e6 never hit them again; collinear
   triangles are never hit, by any accelerator.

Examples are derandomised (the same on every run) and no example database is written; a
failure prints the falsifying example, which is its own seed.
"""
import os
import subprocess
import sys

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, assume, given, settings, strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

import tracer as tr  # noqa: E402
from reference.compare import primitive_distance  # noqa: E402 - numpy only

PRECISIONS = ["float32", "float64"]
ACCELS = tr.accelerators()
SETTINGS = dict(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# ---- a small fixed scene: spheres, a closed mesh, an open jittered sheet (and, when the core
# has them, a superellipsoid and a conoid) ------------------------------------------------------------
SURFACE = {}          # geom id -> distance-like function of world points, for analytic shapes


def _scene():
    rng = np.random.default_rng(11)
    SURFACE.clear()
    s = tr.Scene()
    s.add_sphere((0.3, -0.2, 0.1), 0.7)
    s.add_sphere((-1.1, 0.4, -0.3), 0.35)
    t = (1 + 5 ** 0.5) / 2
    V = np.array([(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t),
                  (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)], float)
    F = np.array([(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
                  (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
                  (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)])
    s.add_mesh(V / np.linalg.norm(V[0]) * 0.6 + [1.0, 0.8, -0.5], F)
    xs = np.linspace(-2, 2, 5)
    X, Y = np.meshgrid(xs, xs)
    G = np.stack([X.ravel(), Y.ravel(), -1.2 + rng.uniform(-0.1, 0.1, X.size)], axis=1)
    quads = [(i * 5 + j, i * 5 + j + 1, i * 5 + j + 6) for i in range(4) for j in range(4)]
    quads += [(i * 5 + j, i * 5 + j + 6, i * 5 + j + 5) for i in range(4) for j in range(4)]
    s.add_mesh(G, np.array(quads))
    if hasattr(s, "add_superellipsoid"):
        from tracer import shapes
        se = dict(center=(-0.6, -0.9, 0.6), radii=(0.5, 0.4, 0.6), e1=0.2, e2=2.5, rotation=((1, 2, 3), 30))
        co = dict(center=(1.2, -1.0, -0.4), width=1.0, depth=0.8, height=0.6)
        g = s.add_superellipsoid(**se)
        shape = shapes.Superellipsoid.make(**se)
        # N = F^(e1/2) is 1-homogeneous: |N - 1| is the relative distance to the surface
        SURFACE[g] = lambda P, sh=shape: np.abs(sh.inside_outside(P) ** (sh.e1 / 2) - 1) * 0.6
        g = s.add_conoid(**co)
        patch = shapes.conoid(**co)
        SURFACE[g] = lambda P, pa=patch: np.abs(pa.residual(P)[0])
    return s



SCENE = _scene()
EXTENT = 2.5          # every surface lies within this distance of the origin

# ---- strategies ------------------------------------------------------------------------------------
finite = st.floats(-8, 8, allow_nan=False, allow_infinity=False)
component = st.one_of(finite, st.sampled_from([0.0, -0.0, 5e-324, -1e-310, 1e-40, 1e-20, -1e-7,
                                               1.0, -1.0, 1e7, -3e15]))


@st.composite
def rays(draw, max_n=24):
    n = draw(st.integers(1, max_n))
    O = draw(hnp.arrays(np.float64, (n, 3), elements=finite))
    D = draw(hnp.arrays(np.float64, (n, 3), elements=component))
    length = draw(st.sampled_from([1.0, 1e-20, 1e-3, 7.0, 1e20]))
    tnear = draw(st.one_of(st.just(0.0), st.floats(0, 5), hnp.arrays(np.float64, n, elements=st.floats(0, 5))))
    tfar = draw(st.one_of(st.just(np.inf), st.floats(0, 20), hnp.arrays(np.float64, n, elements=st.floats(0, 20))))
    return O, D * length, tnear, tfar


def _interval(x, n):
    return np.broadcast_to(np.asarray(x, float), (n,))


# ---- 2. invariants ------------------------------------------------------------------------------------
@pytest.mark.parametrize("precision", PRECISIONS)
@settings(max_examples=60, **SETTINGS)
@given(r=rays(), accel=st.sampled_from(ACCELS))
def test_hits_lie_in_the_interval_on_their_surface_and_occluded_agrees(precision, accel, r):
    O, D, tnear, tfar = r
    n = len(O)
    h = SCENE.intersect(O, D, accel=accel, precision=precision, tnear=tnear, tfar=tfar)
    tn, tf = _interval(tnear, n), _interval(tfar, n)
    hit = h.geom_id >= 0
    # Misses: t = inf, both ids -1, zero fields.
    assert np.all(np.isinf(h.t[~hit])) and np.all(h.prim_id[~hit] == -1)
    assert np.all(h.u[~hit] == 0) and np.all(h.ng[~hit] == 0)
    # Hits: tnear <= t <= tfar (Embree's rule, DESIGN.md section 3), finite, u v in range.
    assert np.all(np.isfinite(h.t[hit])), h.t[hit]
    assert np.all((h.t[hit] >= tn[hit]) & (h.t[hit] <= tf[hit])), (h.t[hit], tn[hit], tf[hit])
    assert np.all(np.isfinite(h.u[hit]) & np.isfinite(h.v[hit]) & np.all(np.isfinite(h.ng[hit]), axis=1))
    # Hit points on the surface they report: within rounding of the coordinates involved
    # (the point's distance to the surface is well conditioned even for grazing rays).
    P = O[hit] + h.t[hit, None] * D[hit]
    eps = np.finfo(np.float32 if precision == "float32" else np.float64).eps
    scale = EXTENT + np.max(np.abs(O[hit]), axis=1, initial=0) + np.linalg.norm(P, axis=1)
    dist = primitive_distance(SCENE, h.geom_id[hit], h.prim_id[hit], P)
    for g, fn in SURFACE.items():
        sel = h.geom_id[hit] == g
        if sel.any():
            dist[sel] = fn(P[sel])
    assert np.all(dist <= 256 * eps * scale), (dist, 256 * eps * scale)
    # occluded is "some hit in the interval": the same rays, the same interval.
    occ = SCENE.occluded(O, D, accel=accel, precision=precision, tnear=tnear, tfar=tfar)
    np.testing.assert_array_equal(occ, hit, err_msg=f"{accel} {precision}: occluded vs intersect")


@pytest.mark.parametrize("precision", PRECISIONS)
@settings(max_examples=40, **SETTINGS)
@given(r=rays(max_n=40))
def test_every_accelerator_agrees_with_brute_force(precision, r):
    O, D, tnear, tfar = r
    ref = SCENE.intersect(O, D, accel="brute", precision=precision, tnear=tnear, tfar=tfar)
    for accel in ACCELS:
        h = SCENE.intersect(O, D, accel=accel, precision=precision, tnear=tnear, tfar=tfar)
        # A tie (another primitive at the same t, on a shared edge) is not a disagreement.
        np.testing.assert_array_equal(h.geom_id >= 0, ref.geom_id >= 0, err_msg=accel)
        both = (h.geom_id >= 0) & (ref.geom_id >= 0)
        np.testing.assert_allclose(h.t[both], ref.t[both], rtol=1e-6 if precision == "float32" else 1e-12,
                                   err_msg=accel)


@settings(max_examples=30, **SETTINGS)
@given(r=rays(), dtype=st.sampled_from([np.float16, np.float32, np.float64, np.longdouble, np.int32, np.int64]),
       layout=st.sampled_from(["C", "F", "strided", "broadcast"]))
def test_dtype_and_layout_do_not_change_the_answer(r, dtype, layout):
    O, D, _, _ = r
    with np.errstate(over="ignore", invalid="ignore"):
        O2, D2 = O.astype(dtype), D.astype(dtype)
    if layout == "F":
        O2, D2 = np.asfortranarray(O2), np.asfortranarray(D2)
    elif layout == "strided":
        O2 = np.repeat(O2, 2, axis=0)[::2]
        D2 = np.repeat(D2, 2, axis=0)[::2]
    elif layout == "broadcast":
        O2 = np.broadcast_to(O2[:1], O2.shape)
    h = SCENE.intersect(O2, D2)
    # The API converts once to float64: the answer is that of the converted arrays.
    ref = SCENE.intersect(np.array(O2, dtype=np.float64), np.array(D2, dtype=np.float64))
    for f in ("t", "geom_id", "prim_id", "u", "v", "ng"):
        np.testing.assert_array_equal(getattr(h, f), getattr(ref, f), err_msg=f"{dtype} {layout} {f}")


@settings(max_examples=30, **SETTINGS)
@given(r=rays(), precision=st.sampled_from(PRECISIONS))
def test_spawned_origins_are_finite_and_off_the_surface(r, precision):
    # For every hit, the spawn point of a ray leaving to either side is finite and lies on
    # that side of the surface's tangent plane (never behind it).
    O, D, _, _ = r
    h = SCENE.intersect(O, D, precision=precision)
    hit = h.geom_id >= 0
    if not hit.any():
        return
    n = h.ng / np.maximum(np.linalg.norm(h.ng, axis=1, keepdims=True), 1e-300)
    P = O + np.where(hit, h.t, 0)[:, None] * D
    for side in (1.0, -1.0):
        W = np.where(hit[:, None], side * n, 1.0)
        S = SCENE.spawn(O, D, W, precision=precision)
        assert np.all(np.isnan(S[~hit]))
        assert np.all(np.isfinite(S[hit]))
        # On the leaving side of the surface (allowing P's own rounding in the comparison).
        eps = np.finfo(np.float32 if precision == "float32" else np.float64).eps
        slack = 64 * eps * (EXTENT + np.linalg.norm(P[hit], axis=1))
        assert np.all(np.sum((S[hit] - P[hit]) * (side * n[hit]), axis=1) > -slack)


# ---- 3. scale extremes (issue 11, items 7, 18, 19) ------------------------------------------------------
def _scaled_scene(sc):
    """SCENE's spheres and meshes scaled by sc (the analytic shapes have radius limits)."""
    s = tr.Scene()
    s.add_sphere((0.3 * sc, -0.2 * sc, 0.1 * sc), 0.7 * sc)
    s.add_sphere((-1.1 * sc, 0.4 * sc, -0.3 * sc), 0.35 * sc)
    for g in (2, 3):
        V, F = SCENE.mesh(g)
        s.add_mesh(V * sc, F)
    return s


EXPONENTS = {"float32": (-120, 120), "float64": (-1000, 1000)}


@pytest.mark.parametrize("precision", PRECISIONS)
@settings(max_examples=25, **SETTINGS)
@given(r=rays(), data=st.data())
def test_scaling_by_a_power_of_two_changes_no_hit(precision, r, data):
    # Scaling scene and origins by 2^e is exact, so from the smallest normal coordinates to
    # REAL_MAX / 4 every hit must be the same, with t scaled exactly (docs/stability.md, Limits).
    O, D, _, _ = r
    e = data.draw(st.integers(*EXPONENTS[precision]), label="exponent")
    accel = data.draw(st.sampled_from(ACCELS), label="accel")
    sc = 2.0 ** e
    base = _scaled_scene(1.0).intersect(O, D, precision=precision, accel=accel)
    h = _scaled_scene(sc).intersect(O * sc, D, precision=precision, accel=accel)
    # Except where a hit distance, scaled or not, passes REAL_MAX / 4 (a tiny direction gives a
    # huge t): there one of the two may overflow to a miss.
    big = np.finfo(np.float32 if precision == "float32" else np.float64).max / 4
    with np.errstate(over="ignore"):
        near_overflow = ((base.geom_id >= 0) & ((base.t > big) | (base.t * sc > big))
                         | (h.geom_id >= 0) & ((h.t > big) | (h.t / sc > big)))
    keep = ~near_overflow
    np.testing.assert_array_equal(h.geom_id[keep], base.geom_id[keep])
    np.testing.assert_array_equal(h.prim_id[keep], base.prim_id[keep])
    np.testing.assert_array_equal(h.t[keep] / sc, base.t[keep])


@st.composite
def slivers(draw):
    """A triangle of aspect ratio (longest edge / height) 10 to 1e6, anywhere in size and place."""
    vec = hnp.arrays(np.float64, 3, elements=st.floats(-4, 4))
    a, b, w = draw(vec), draw(vec), draw(vec)
    n = np.cross(b - a, w)
    assume(np.linalg.norm(b - a) > 1e-3 and np.linalg.norm(n) > 1e-3 * np.linalg.norm(b - a))
    aspect = 10.0 ** draw(st.floats(1, 6))
    c = a + draw(st.floats(0.02, 0.98)) * (b - a) + n / np.linalg.norm(n) * np.linalg.norm(b - a) / aspect
    scale = 2.0 ** draw(st.integers(-20, 20))
    return np.array([a, b, c]) * scale


@pytest.mark.parametrize("precision", PRECISIONS)
@settings(max_examples=40, **SETTINGS)
@given(V=slivers(), seed=st.integers(0, 2**32 - 1))
def test_rays_spawned_on_a_sliver_never_hit_it_again(precision, V, seed):
    rng = np.random.default_rng(seed)
    s = tr.Scene()
    s.add_mesh(V, np.array([[0, 1, 2]]))
    P = rng.dirichlet([1, 1, 1], 64) @ V
    O = P + unit(rng.normal(size=3)) * np.abs(V).max()
    W = unit(rng.normal(size=(64, 3)))
    S = s.spawn(O, P - O, W, precision=precision)
    ok = np.isfinite(S).all(axis=1)
    assert not s.occluded(S[ok], W[ok], precision=precision).any()


@settings(max_examples=40, **SETTINGS)
@given(a=hnp.arrays(np.int64, 3, elements=st.integers(-50, 50)),
       b=hnp.arrays(np.int64, 3, elements=st.integers(-50, 50)),
       k=st.integers(-8, 12), e=st.integers(-60, 60), seed=st.integers(0, 2**32 - 1))
def test_collinear_triangles_are_never_hit(a, b, k, e, seed):
    # A vertex on the line of the other two (k / 4 along it; k = 0 or 4 repeats one): zero area.
    rng = np.random.default_rng(seed)
    V = np.array([a, b, a + (b - a) * (k / 4)], float) * 2.0 ** e
    s = tr.Scene()
    s.add_mesh(V, np.array([[0, 1, 2]]))
    P = V[0] + rng.uniform(-0.2, 1.2, (32, 1)) * (V[1] - V[0])
    O = P + rng.normal(size=(32, 3)) * 2.0 ** e
    for precision in PRECISIONS:
        for accel in ACCELS:
            assert not (s.intersect(O, P - O, precision=precision, accel=accel).geom_id >= 0).any(), accel


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# ---- 1. never a crash (in a child process) --------------------------------------------------------------
CRASH_FUZZ = r'''
import sys, warnings, numpy as np, tracer as tr
warnings.simplefilter("ignore")
from hypothesis import given, settings, strategies as st, HealthCheck
from hypothesis.extra import numpy as hnp
import math

scene = tr.Scene()
scene.add_sphere((0, 0, 0), 1.0)
scene.add_sphere((1e300, 0, 0), 1e300)
scene.add_sphere((0, 0, 1e-300), 1e-300)
scene.add_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1e-30, 1e-30, 0], [1e30, 0, 1]],
               [[0, 1, 2], [0, 3, 1], [2, 4, 0], [0, 0, 0]])
scene.add_mesh(np.zeros((0, 3)), np.zeros((0, 3), int))
if hasattr(scene, "add_superellipsoid"):
    scene.add_superellipsoid((0, 2, 0), (1e-3, 1, 1e3), e1=0.01, e2=4.0)
    scene.add_superellipsoid((0, -2, 0), (1, 1, 1), e1=4.0, e2=0.01, rotation=((1, 1, 1), 45))
    scene.add_conoid((5, 0, 0), curve="serpentine", line_height=3.0)
    scene.add_cylindroid((-5, 0, 0), curve="parabola", curve2="ellipse")
scene.add_point_light((0, 3, 3), 10)
VALUES = [0.0, -0.0, 5e-324, -5e-324, 1e-310, 1e-45, 1e-20, 1.0, -1.0, 1e20, 3.4e38, 1e308,
          -1.7976931348623157e308, math.inf, -math.inf, math.nan]
value = st.one_of(st.sampled_from(VALUES), st.floats(allow_nan=True, allow_infinity=True))
DTYPES = [np.float16, np.float32, np.float64, np.longdouble, np.int8, np.int64, np.uint16, np.bool_,
          np.complex128, object]

@st.composite
def array(draw, n=None):
    shape = draw(st.sampled_from([(n or 3, 3), (n or 2, 3), (1, 3), (0, 3), (3,), (3, 2), (2, 3, 1),
                                  (), (4, 4)]))
    a = draw(hnp.arrays(np.float64, shape, elements=value))
    dt = draw(st.sampled_from(DTYPES))
    with np.errstate(all="ignore"):
        try:
            a = a.astype(dt)
        except (TypeError, ValueError, OverflowError):
            pass
    if a.ndim == 2 and draw(st.booleans()):
        a = np.asfortranarray(a)
    if a.ndim == 2 and a.shape[0] > 1 and draw(st.booleans()):
        a = a[::-1]
    return a

def interval(draw):
    return draw(st.one_of(value, hnp.arrays(np.float64, draw(st.sampled_from([3, 2, 1, 0])),
                                             elements=value), st.just([1, 2, 3]), st.just("x")))

@settings(max_examples=int(sys.argv[1]), deadline=None, derandomize=True, database=None,
          suppress_health_check=list(HealthCheck))
@given(data=st.data())
def fuzz(data):
    n = data.draw(st.sampled_from([1, 2, 3]))
    O, D, W = data.draw(array(n)), data.draw(array(n)), data.draw(array(n))
    kw = dict(tnear=interval(data.draw), tfar=interval(data.draw))
    acc = data.draw(st.sampled_from(tr.accelerators() + ["nope"]))
    prec = data.draw(st.sampled_from(["float32", "float64", "float16"]))
    threads = data.draw(st.sampled_from([None, 1, 2, 0, -1, 1.5]))
    params = {}
    if data.draw(st.booleans()):
        try:
            for name, p in tr.accelerator_params(acc).items():
                if data.draw(st.booleans()):
                    params[name] = data.draw(st.one_of(st.sampled_from([-1, 0, 1, 2, 64, 10**9, 1e300,
                                                                        math.nan, "paper", "exact", "x"]),
                                                       st.just(p["default"])))
        except ValueError:
            pass
    calls = [lambda: scene.intersect(O, D, accel=acc, precision=prec, threads=threads, stats=True, **kw, **params),
             lambda: scene.occluded(O, D, accel=acc, precision=prec, threads=threads, **kw, **params),
             lambda: scene.spawn(O, D, W, accel=acc, precision=prec, threads=threads, **params),
             lambda: scene.build(acc, precision=prec, **params)]
    for call in calls:
        try:
            out = call()
        except ValueError:
            continue
        if hasattr(out, "t"):
            assert np.all((out.geom_id >= 0) | np.isinf(out.t))
            assert not np.any(np.isnan(out.t))
    if data.draw(st.integers(0, 9)) == 0:
        try:
            cam = tr.Camera(tuple(data.draw(st.lists(value, min_size=3, max_size=3))),
                            (0, 0, 0), (0, 1, 0), data.draw(st.sampled_from([1e-3, 40, 179.9, math.nan])))
        except ValueError:
            return
        try:
            img = tr.render(scene, cam, data.draw(st.sampled_from([1, 3, 0])), 2, accel=acc,
                            precision=prec, max_depth=data.draw(st.sampled_from([0, 3, 60])),
                            min_weight=data.draw(st.sampled_from([0.0, 1e-4, 0.5, -1.0, math.nan])),
                            **{k: v for k, v in params.items() if k != "max_depth"})
        except ValueError:
            return
        assert img.shape == (2, img.shape[1], 3)    # radiance may overflow near 1e300 spheres

fuzz()
print("FUZZ-OK", tr._core.__file__)
'''


@pytest.mark.parametrize("examples", [300])
def test_random_input_never_crashes_the_process(examples):
    # A child process, so a segfault or abort is a test failure, not the end of the suite.
    # The child imports the tracer this process imported (tools/sanitize.sh's build, say).
    root = os.path.dirname(os.path.dirname(os.path.abspath(tr.__file__)))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([root] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    r = subprocess.run([sys.executable, "-P", "-c", CRASH_FUZZ, str(examples)], capture_output=True,
                       text=True, timeout=600, env=env)
    assert r.returncode != 0 or f"FUZZ-OK {tr._core.__file__}" in r.stdout, \
        f"the child imported another tracer core: {r.stdout[-500:]}"
    assert r.returncode == 0 and "FUZZ-OK" in r.stdout, (
        f"rc={r.returncode}" + (f" (killed by signal {-r.returncode})" if r.returncode < 0 else "") + "\n"
        f"stdout: {r.stdout[-3000:]}\nstderr: {r.stderr[-6000:]}")

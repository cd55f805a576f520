"""The tracer's hits against Intel Embree (reference.embree), and the adapter against numpy.

Assumption about float32: Embree only takes float32, so every mesh and ray here is rounded to
float32 first (embree.triangle_scene, embree.round_rays) and the tracer, in both precisions,
gets exactly those rounded values as float64. Then the only differences left are the two
sides' arithmetic, which compare.hits judges with its stated tolerances: t within
compare.T_RTOL (1e-5) of the coordinates' scale measured across the surface, and no hit/miss
or prim_id disagreement except ties on shared edges, open borders and silhouettes.
"""
import numpy as np
import pytest

import tracer as tr
import util
from reference import compare

pytestmark = pytest.mark.reference

embree = pytest.importorskip("reference.embree")
SEED = 20240611
PRECISIONS = ["float64", "float32"]


@pytest.fixture(scope="module")
def embreex():
    return pytest.importorskip("embreex")


# ---- meshes -------------------------------------------------------------------------------------
def icosphere(subdivisions=2):
    return util.icosphere(level=subdivisions)


def box():
    V = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], np.int32)
    return V, F


def heightfield(rng, n=8):
    """An open mesh: a random height field over [-1, 1]^2, 2 n^2 triangles."""
    x = np.linspace(-1, 1, n + 1)
    X, Y = np.meshgrid(x, x)
    V = np.stack([X.ravel(), Y.ravel(), 0.3 * rng.uniform(-1, 1, X.size)], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int32)
    return V, F


def soup(rng, n=40):
    """An open, self-intersecting soup of random triangles in [-1, 1]^3."""
    V = rng.uniform(-1, 1, size=(3 * n, 3))
    return V, np.arange(3 * n, dtype=np.int32).reshape(n, 3)


MESHES = {"icosphere": (lambda rng: icosphere(2), True), "box": (lambda rng: box(), True),
          "heightfield": (heightfield, False), "soup": (soup, False)}
PLACEMENTS = {"unit": (1.0, 0.0), "far": (1.0, 1e3), "large": (1e4, 0.0), "tiny": (1e-4, 0.0),
              "tiny_far": (1e-2, 1e2)}


def make_case(mesh, placement, seed):
    rng = np.random.default_rng(seed)
    make, closed = MESHES[mesh]
    V, F = make(rng)
    scale, offset = PLACEMENTS[placement]
    V = V * scale + offset * np.array([1.0, -0.7, 0.4])
    scene = tr.Scene()
    scene.add_mesh(V, F)
    tri, _ = embree.triangle_scene(scene)
    return tri, closed, rng


# ---- rays ---------------------------------------------------------------------------------------
def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def case_rays(scene, closed, rng, n=600):
    """Random and adversarial rays for one mesh: random in/around its box; aimed at edge points
    and vertices from outside; axis-parallel; grazing (almost in a face's plane); from inside
    (closed meshes). Returns float32-rounded (O, D) and a label per ray."""
    V, F = scene.mesh(0)
    lo, hi = V.min(axis=0), V.max(axis=0)
    c, size = (lo + hi) / 2, float(np.max(hi - lo))
    parts = []
    # random: origins around the box, directions uniform
    parts.append((rng.uniform(lo - 0.5 * size, hi + 0.5 * size, (n, 3)),
                  _unit(rng.normal(size=(n, 3))), "random"))
    # at edges and vertices, from 2 sizes away
    f = F[rng.integers(0, len(F), n)]
    a = rng.integers(0, 3, n)
    va, vb = V[f[np.arange(n), a]], V[f[np.arange(n), (a + 1) % 3]]
    s = rng.uniform(size=(n, 1))
    s[: n // 4] = 0.0
    target = va + s * (vb - va)
    d = _unit(rng.normal(size=(n, 3)))
    parts.append((target - 2 * size * d, d, "edge/vertex"))
    # axis-parallel, through random points of the box and through vertices
    axis = np.eye(3)[rng.integers(0, 3, n)] * rng.choice([-1.0, 1.0], (n, 1))
    through = np.where(rng.uniform(size=(n, 1)) < 0.5, rng.uniform(lo, hi, (n, 3)),
                       V[rng.integers(0, len(V), n)])
    parts.append((through - 2 * size * axis, axis, "axis"))
    # grazing: in a face's plane up to 1e-3 rad, through a point of the face
    f = rng.integers(0, len(F), n)
    v0, v1, v2 = (V[F[f, k]] for k in range(3))
    nrm = _unit(np.cross(v1 - v0, v2 - v0))
    tang = _unit(np.cross(nrm, rng.normal(size=(n, 3))))
    d = _unit(tang + rng.uniform(-1e-3, 1e-3, (n, 1)) * nrm)
    b = rng.dirichlet([1, 1, 1], n)
    p = b[:, :1] * v0 + b[:, 1:2] * v1 + b[:, 2:] * v2
    parts.append((p - 2 * size * d, d, "grazing"))
    if closed:
        parts.append((c + 0.05 * size * rng.uniform(-1, 1, (n, 3)), _unit(rng.normal(size=(n, 3))),
                      "inside"))
    O = np.concatenate([q[0] for q in parts])
    D = np.concatenate([q[1] for q in parts])
    labels = np.concatenate([np.full(len(q[0]), q[2]) for q in parts])
    O, D = embree.round_rays(O, D)
    return O, D, labels


def _message(rep, O, D, ours, ref, labels, context):
    lines = [f"{context}: {({k: v for k, v in rep.items() if k != 'examples'})}"]
    for kind in ("hit_miss", "prim", "t"):
        for i in rep["examples"][kind][:4]:
            lines.append(f"  {kind} ray {i} ({labels[i]}): O={O[i].tolist()} D={D[i].tolist()} "
                         f"ours t={ours.t[i]!r} prim={ours.prim_id[i]} | embree t={ref.t[i]!r} "
                         f"prim={ref.prim_id[i]}")
    return "\n".join(lines)


# ---- the tracer against Embree -----------------------------------------------------------------
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("placement", list(PLACEMENTS))
@pytest.mark.parametrize("mesh", list(MESHES))
@pytest.mark.parametrize("accel", tr.accelerators())
def test_hits_agree_with_embree(accel, mesh, placement, precision):
    seed = SEED + 7 * list(MESHES).index(mesh) + list(PLACEMENTS).index(placement)
    scene, closed, rng = make_case(mesh, placement, seed)
    O, D, labels = case_rays(scene, closed, rng)
    ref = embree.intersect(scene, O, D)
    ours = scene.intersect(O, D, accel=accel, precision=precision)
    rep = compare.hits(ours, ref, O, D, scene=scene)
    context = f"accel={accel} {precision} mesh={mesh} placement={placement} seed={seed}"
    assert rep["ok"], _message(rep, O, D, ours, ref, labels, context)
    if closed:
        inside = labels == "inside"
        np.testing.assert_array_equal(ours.geom_id[inside] >= 0, True,
                                      err_msg=f"{context}: a ray from inside a closed mesh missed")
    # Same primitive -> same barycentrics: Embree's float32 u, v on float32 inputs are good to
    # ~1e-4 of the triangle (notes/embreex.md measured 4.4e-5) when the ray meets the face at
    # a fair angle (|cos| > 0.05; the error grows as 1/|cos|); far/tiny meshes lose digits.
    ng = ref.ng / np.maximum(np.linalg.norm(ref.ng, axis=1, keepdims=True), 1e-300)
    same = (ours.prim_id == ref.prim_id) & (ref.prim_id >= 0)
    same &= np.abs(np.einsum("ij,ij->i", ng, _unit(D))) > 0.05
    if placement == "unit":
        np.testing.assert_allclose(ours.u[same], ref.u[same], atol=1e-3, err_msg=context)
        np.testing.assert_allclose(ours.v[same], ref.v[same], atol=1e-3, err_msg=context)
        # ng: exactly cross(v1 - v0, v2 - v0) on both sides, Embree in float32.
        np.testing.assert_allclose(ours.ng[same], ref.ng[same], rtol=1e-5,
                                   atol=1e-6 * np.abs(ref.ng).max(), err_msg=context)


@pytest.mark.parametrize("accel", tr.accelerators())
def test_occluded_agrees_with_embree(accel):
    scene, closed, rng = make_case("icosphere", "unit", SEED)
    O, D, labels = case_rays(scene, closed, rng, n=300)
    tfar = rng.uniform(0.0, 4.0, len(O))
    ref_hits = embree.intersect(scene, O, D, tfar=tfar)
    ref = embree.occluded(scene, O, D, tfar=tfar)
    np.testing.assert_array_equal(ref, ref_hits.geom_id >= 0)   # the adapter's two answers
    ours = scene.occluded(O, D, tfar=tfar, accel=accel)
    ours_hits = scene.intersect(O, D, tfar=tfar, accel=accel)
    # The tracer's any-hit answer is its closest-hit answer, ray by ray.
    np.testing.assert_array_equal(ours, ours_hits.geom_id >= 0, err_msg=f"{accel} seed {SEED}")
    # Against Embree: differences only where the closest hits tie (edge, border, tfar).
    rep = compare.hits(ours_hits, ref_hits, O, D, scene=scene, tfar=tfar)
    assert rep["hit_miss"] == 0, _message(rep, O, D, ours_hits, ref_hits, labels, f"{accel}")
    assert np.count_nonzero(ours != ref) == rep["hit_miss_ties"]


# ---- the adapter against numpy brute force ------------------------------------------------------
def numpy_hits(V, F, O, D):
    """Closest hits by float64 Moller-Trumbore over all triangles (inclusive edges)."""
    v0, v1, v2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = v1 - v0, v2 - v0
    t_best = np.full(len(O), np.inf)
    prim = np.full(len(O), -1)
    u_best, v_best = np.zeros(len(O)), np.zeros(len(O))
    for k in range(len(F)):
        p = np.cross(D, e2[k])
        det = p @ e1[k]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = O - v0[k]
            u = np.einsum("ij,ij->i", s, p) * inv
            q = np.cross(s, e1[k])
            v = np.einsum("ij,ij->i", D, q) * inv
            t = q @ e2[k] * inv
        ok = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t < t_best)
        t_best[ok], prim[ok], u_best[ok], v_best[ok] = t[ok], k, u[ok], v[ok]
    return t_best, prim, u_best, v_best


def test_embree_matches_numpy_brute_force():
    rng = np.random.default_rng(SEED)
    V, F = icosphere(2)
    V = V * 1.7 + [0.3, -0.2, 0.5]
    scene = tr.Scene()
    scene.add_mesh(V, F)
    tri, _ = embree.triangle_scene(scene)
    Vr, Fr = tri.mesh(0)
    O, D = embree.round_rays(rng.uniform(-4, 4, (3000, 3)), _unit(rng.normal(size=(3000, 3))))
    ref = embree.intersect(tri, O, D)
    t, prim, u, v = numpy_hits(Vr, Fr, O, D)
    np.testing.assert_array_equal(ref.geom_id >= 0, prim >= 0, err_msg=f"seed {SEED}")
    same = (ref.prim_id == prim) & (prim >= 0)
    # Random rays rarely pass within float32 noise of an edge: ids agree on >= 99.5%.
    assert same.sum() >= 0.995 * (prim >= 0).sum(), f"seed {SEED}"
    # t: Embree float32 on float32 inputs, relative 1e-6 (measured <= 3.1e-7 in the notes).
    np.testing.assert_allclose(ref.t[same], t[same], rtol=1e-6, err_msg=f"seed {SEED}")
    # u, v: weights of v1 and v2 (Embree's convention), float32 arithmetic on small triangles.
    np.testing.assert_allclose(ref.u[same], u[same], atol=2e-4)
    np.testing.assert_allclose(ref.v[same], v[same], atol=2e-4)
    ng = np.cross(Vr[Fr[prim[same], 1]] - Vr[Fr[prim[same], 0]],
                  Vr[Fr[prim[same], 2]] - Vr[Fr[prim[same], 0]])
    np.testing.assert_allclose(ref.ng[same], ng, rtol=1e-4, atol=1e-6)
    # misses: the tracer's encoding, not embreex's 1e37
    miss = prim < 0
    assert np.all(np.isinf(ref.t[miss])) and np.all(ref.prim_id[miss] == -1)
    assert np.all(ref.u[miss] == 0) and np.all(ref.ng[miss] == 0)


def test_embree_adapter_interval_ids_and_shapes():
    scene = tr.Scene()
    scene.add_sphere((0, 0, 0), 0.5)                        # geom 0: analytic, not in Embree
    T = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    scene.add_mesh(T, [[0, 1, 2]])                          # geom 1 at z = 0
    scene.add_mesh(T + [0, 0, -1], [[0, 1, 2]])             # geom 2 at z = -1
    es = embree.EmbreeScene(scene)
    assert es.skipped == [(0, "sphere")]
    O = np.array([[0.2, 0.3, 5.0]] * 4)
    D = np.array([[0, 0, -2.0]] * 4)                        # t in units of |D|: 2.5 and 3.0
    h = es.intersect(O, D, tfar=[np.inf, 2.6, 2.4, 2.5])
    np.testing.assert_array_equal(h.geom_id, [1, 1, -1, 1])   # tfar inclusive (Embree's rule)
    np.testing.assert_allclose(h.t[[0, 1, 3]], 2.5)
    assert h.t[2] == np.inf and h.prim_id[2] == -1
    h = es.intersect(O, D, tnear=2.6)                       # emulated tnear: the next triangle
    np.testing.assert_array_equal(h.geom_id, [2] * 4)
    np.testing.assert_allclose(h.t, 3.0, rtol=1e-6)
    np.testing.assert_allclose(h.u, 0.2, atol=1e-6)
    np.testing.assert_allclose(h.v, 0.3, atol=1e-6)
    np.testing.assert_allclose(h.ng, [[0, 0, 1]] * 4)
    np.testing.assert_array_equal(es.occluded(O, D, tfar=[2.4, 2.5, 2.6, 1.0]),
                                  [False, True, True, False])
    # Shapes are checked before embreex sees them (it would read out of bounds).
    with pytest.raises(ValueError, match="same shape"):
        es.intersect(np.zeros((5, 3)), np.ones((2, 3)))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        es.intersect(np.zeros((5, 2)), np.ones((5, 2)))
    with pytest.raises(ValueError, match="tfar"):
        es.intersect(np.zeros((5, 3)), np.ones((5, 3)), tfar=np.ones(4))
    # one direction broadcasts; no rays is no hits; NaN and zero directions are misses
    assert len(es.intersect(np.zeros((3, 3)) + [0.2, 0.3, 5], [[0, 0, -1]]).t) == 3
    assert len(es.intersect(np.zeros((0, 3)), np.zeros((0, 3)))) == 0
    h = es.intersect([[0.2, 0.3, 5], [0.2, 0.3, 5]], [[np.nan, 0, -1], [0, 0, 0]])
    np.testing.assert_array_equal(h.geom_id, [-1, -1])


def test_embree_threads_do_not_change_hits():
    rng = np.random.default_rng(SEED)
    scene, closed, rng = make_case("icosphere", "unit", SEED)
    O, D = embree.round_rays(rng.uniform(-2, 2, (150_000, 3)), _unit(rng.normal(size=(150_000, 3))))
    es = embree.EmbreeScene(scene)
    a = es.intersect(O, D, threads=1)
    b = es.intersect(O, D, threads=2)
    for name in ("t", "geom_id", "prim_id", "u", "v", "ng"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_embree_cache_follows_scene_changes():
    scene = tr.Scene()
    T = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    scene.add_mesh(T, [[0, 1, 2]])
    O, D = np.array([[0.2, 0.3, 5.0]]), np.array([[0, 0, -1.0]])
    assert embree.intersect(scene, O, D).geom_id[0] == 0
    scene.add_mesh(T + [0, 0, 1], [[0, 1, 2]])              # nearer: must be seen
    assert embree.intersect(scene, O, D).geom_id[0] == 1

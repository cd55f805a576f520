"""Superellipsoids, conoids and cylindroids, analytic (C core) and tessellated (tracer.shapes);
tessellate=N on every shape; docs/shapes.md.

Reference answers: a closed-form ellipsoid (e1 = e2 = 1), the shapes' own equations (Barr's
inside-outside function, the ruled patch's height equation, Pluecker's cubic), dense sampling
of those equations along the rays (no crossing before the reported hit), Embree for the
tessellations. Every tolerance says why. Seeds are fixed and appear in failure messages.
"""
import math

import numpy as np
import pytest

import tracer as tr
from experiments import shapes_convergence
from tracer import shapes

SEED = 20240605
PRECISIONS = ["float64", "float32"]
GRID = [0.1, 0.25, 0.5, 1.0, 1.5, 2.0, 2.5]      # the exponents of the issue: box-like to pinched


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rays_at(center, rng, n, radius=3.0, spread=1.2):
    """Rays from a sphere of `radius` around center towards random points of a box around it."""
    O = center + radius * unit(rng.normal(size=(n, 3)))
    T = center + rng.uniform(-spread, spread, (n, 3))
    return O, unit(T - O)


SE_KW = dict(center=(0.3, -0.2, 0.1), radii=(1.0, 0.7, 1.3), rotation=((1, 2, 3), 40.0))


def superellipsoid(e1, e2, **kw):
    kw = {**SE_KW, **kw}
    scene = tr.Scene()
    scene.add_superellipsoid(e1=e1, e2=e2, **kw)
    return scene, shapes.Superellipsoid.make(e1=e1, e2=e2, **kw)


# ---- superellipsoid: the ellipsoid case ---------------------------------------------------------
def ellipsoid_t(center, M, O, D):
    """Closest t >= 0 on the ellipsoid |M (P - c)| = 1 (float64 closed form), inf on a miss, and
    the discriminant relative to b^2 (small: a graze)."""
    q0, dq = (O - center) @ M.T, D @ M.T
    a, b, c = (dq * dq).sum(1), (q0 * dq).sum(1), (q0 * q0).sum(1) - 1
    disc = b * b - a * c
    sq = np.sqrt(np.maximum(disc, 0))
    qq = -(b + np.copysign(sq, b))
    t0, t1 = c / qq, qq / a
    lo, hi = np.minimum(t0, t1), np.maximum(t0, t1)
    t = np.where(lo >= 0, lo, np.where(hi >= 0, hi, np.inf))
    return np.where(disc >= 0, t, np.inf), disc / np.maximum(b * b, 1e-300)


def test_e1_e2_one_is_the_ellipsoid_and_the_sphere():
    rng = np.random.default_rng(SEED)
    O, D = rays_at(np.array(SE_KW["center"]), rng, 4000)
    scene, se = superellipsoid(1.0, 1.0)
    h = scene.intersect(O, D)
    t_ref, rel_disc = ellipsoid_t(se.center, (se.R / se.radii).T, O, D)
    graze = np.abs(rel_disc) < 1e-9          # tangent rays: hit or miss is rounding
    np.testing.assert_array_equal(np.isfinite(h.t)[~graze], np.isfinite(t_ref)[~graze],
                                  err_msg=f"seed {SEED}: hit/miss differs from the ellipsoid")
    both = np.isfinite(h.t) & np.isfinite(t_ref) & ~graze
    # 1e-9 relative (the issue): the root finder converges to a few ulps away from grazes.
    np.testing.assert_allclose(h.t[both], t_ref[both], rtol=1e-9, err_msg=f"seed {SEED}")
    # Outward unit normal: the ellipsoid's gradient M^T M (P - c), normalised.
    P = O[both] + h.t[both, None] * D[both]
    M = (se.R / se.radii).T
    n_ref = unit((P - se.center) @ M.T @ M)
    np.testing.assert_allclose(h.ng[both], n_ref, atol=1e-9)
    assert np.all(h.prim_id[both] == 0)

    # Equal radii: the analytic sphere, to the same 1e-9.
    s2 = tr.Scene()
    s2.add_superellipsoid(center=(0.3, -0.2, 0.1), radii=(1, 1, 1))
    s3 = tr.Scene()
    s3.add_sphere((0.3, -0.2, 0.1), 1.0)
    a, b = s2.intersect(O, D), s3.intersect(O, D)
    _, rel_disc = ellipsoid_t(np.array([0.3, -0.2, 0.1]), np.eye(3), O, D)
    ok = np.abs(rel_disc) > 1e-9
    np.testing.assert_array_equal(a.geom_id[ok], b.geom_id[ok])
    m = ok & np.isfinite(b.t)
    np.testing.assert_allclose(a.t[m], b.t[m], rtol=1e-9)
    np.testing.assert_allclose(a.ng[m], b.ng[m], atol=1e-9)


# ---- superellipsoid: hits lie on the surface, and none is missed --------------------------------
def first_inside(se, O, D, tmax, n=1500):
    """Dense sampling of N = F^(e1/2) on [0, tmax) of each ray: whether it leaves the side it
    starts on by more than 1e-7 (a crossing the tracer should have reported first)."""
    u = np.linspace(0.0, 1.0, n)[None, :] * (tmax[:, None] * (1 - 1e-9))
    P = O[:, None, :] + u[..., None] * D[:, None, :]
    N = se.inside_outside(P.reshape(-1, 3)).reshape(u.shape) ** (se.e1 / 2)
    start_inside = N[:, 0] < 1
    return np.where(start_inside, (N > 1 + 1e-7).any(1), (N < 1 - 1e-7).any(1))


@pytest.mark.parametrize("e1", GRID)
def test_superellipsoid_hits_on_the_surface_and_first(e1):
    rng = np.random.default_rng(SEED + int(100 * e1))
    for e2 in GRID:
        scene, se = superellipsoid(e1, e2)
        O, D = rays_at(se.center, rng, 160)
        # and rays from inside (refraction), from points between the centre and the surface
        eta, om = rng.uniform(-1.5, 1.5, 60), rng.uniform(-3.1, 3.1, 60)
        Oin = se.center + (se.point(eta, om) - se.center) * rng.uniform(0.05, 0.95, (60, 1))
        O, D = np.vstack([O, Oin]), np.vstack([D, unit(rng.normal(size=(60, 3)))])
        h = scene.intersect(O, D)
        hit = np.isfinite(h.t)
        assert hit[160:].all(), f"e1={e1} e2={e2} seed={SEED}: a ray from inside missed"
        N = se.inside_outside(O[hit] + h.t[hit, None] * D[hit]) ** (e1 / 2)
        # |N - 1| <= 1e-10: the root is refined to the noise of N's evaluation (measured
        # <= 4e-12 over exponents 0.02..4; docs/shapes.md).
        assert np.abs(N - 1).max() < 1e-10, f"e1={e1} e2={e2}: |N-1| = {np.abs(N - 1).max():.2e}"
        missed = first_inside(se, O, D, np.where(hit, h.t, 6.0))
        assert not missed.any(), (f"e1={e1} e2={e2} seed={SEED}: rays {np.flatnonzero(missed)[:5]} "
                                  "cross the surface before the reported hit (or miss)")


def test_superellipsoid_exponent_range_is_enforced():
    s = tr.Scene()
    s.add_superellipsoid(e1=0.01, e2=5.0)
    s.add_superellipsoid(e1=5.0, e2=0.01)
    for kw, name in [(dict(e1=5.01), "e1"), (dict(e2=0.005), "e2")]:
        with pytest.raises(ValueError, match=rf"{name} must be in \[0.01, 5"):
            s.add_superellipsoid(**kw)
    with pytest.raises(ValueError, match="e1 must be a positive finite number"):
        s.add_superellipsoid(e1=float("nan"))


@pytest.mark.parametrize("e1, e2", [(1.0, 1.0), (5.0, 1.0), (1.0, 5.0), (5.0, 5.0), (5.0, 0.1), (0.1, 5.0)])
def test_superellipsoid_hit_distance_is_exact_to_rounding(e1, e2):
    """The reported t against the first root of N(o + t d) = 1 on the ray, in 50-digit
    arithmetic: within 1e-14 relative up to the exponent range's top, 5, where the needles'
    cusps make |N - 1| a poor measure of the error (docs/shapes.md, exponent range)."""
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 50
    rng = np.random.default_rng(SEED + int(10 * e1 + e2))
    scene, se = superellipsoid(e1, e2)
    O, D = rays_at(se.center, rng, 200)
    D = unit(D)
    h = scene.intersect(O, D)
    hits = np.flatnonzero(np.isfinite(h.t))[:30]
    assert len(hits) >= 10
    R, c, a = (np.asarray(x, float) for x in (se.R, se.center, se.radii))

    def N1(i, t):    # N - 1 at o + t d, exactly (the shape's parameters as the tracer has them)
        P = [mp.mpf(O[i, k]) + t * mp.mpf(D[i, k]) - mp.mpf(c[k]) for k in range(3)]
        q = [abs(sum(mp.mpf(R[k, j]) * P[k] for k in range(3))) / mp.mpf(a[j]) for j in range(3)]
        F = (q[0] ** (2 / mp.mpf(e2)) + q[1] ** (2 / mp.mpf(e2))) ** (mp.mpf(e2) / e1) + q[2] ** (2 / mp.mpf(e1))
        return F ** (mp.mpf(e1) / 2) - 1

    for i in hits:
        t = mp.mpf(h.t[i])
        lo, hi = t * (1 - mp.mpf("1e-9")), t * (1 + mp.mpf("1e-9"))
        flo, fhi = N1(i, lo), N1(i, hi)
        if flo * fhi > 0:       # a needle tip: in and out within the bracket; the first crossing
            grid = [lo + (hi - lo) * k / 200 for k in range(201)]
            vals = [N1(i, g) for g in grid]
            k = next(k for k in range(200) if vals[k] * vals[k + 1] <= 0)
            lo, hi, flo = grid[k], grid[k + 1], vals[k]
        for _ in range(80):
            mid = (lo + hi) / 2
            fm = N1(i, mid)
            if flo * fm <= 0:
                hi = mid
            else:
                lo, flo = mid, fm
        err = float(abs(t - lo) / lo)
        assert err < 1e-14, f"e1={e1} e2={e2} ray {i}: t off by {err:.2e} relative"


@pytest.mark.parametrize("e", [0.01, 0.1, 0.5])
def test_flat_faces_on_the_bounding_box_are_entered(e):
    """A box-like shape's faces lie within rounding of its bounding box: rays entering through
    them must hit the front face (ng towards the ray), not pass to the back one."""
    s = tr.Scene()
    s.add_superellipsoid(radii=(0.8, 0.8, 0.8), e1=e, e2=e)
    O, D = tr.Camera((-5.0, -6.0, 3.0), (0, 0, 0), (0, 0, 1), 20).rays(120, 120)
    O, D = O.reshape(-1, 3), D.reshape(-1, 3)
    for precision in PRECISIONS:
        h = s.intersect(O, D, precision=precision)
        hit = np.isfinite(h.t)
        facing = np.einsum("ij,ij->i", h.ng[hit], -D[hit])
        assert facing.min() > -1e-6, f"e={e} {precision}: a hit from outside on a back face"


@pytest.mark.parametrize("precision", PRECISIONS)
def test_superellipsoid_float32_agrees_with_float64(precision):
    rng = np.random.default_rng(SEED + 1)
    for e1, e2 in [(0.1, 0.1), (0.5, 2.5), (2.5, 0.5), (1.5, 1.5)]:
        scene, se = superellipsoid(e1, e2)
        O, D = rays_at(se.center, rng, 500)
        a, b = scene.intersect(O, D), scene.intersect(O, D, precision=precision)
        cos = np.abs(np.einsum("ij,ij->i", a.ng, D))
        fair = np.isfinite(a.t) & (cos > 0.1)       # away from silhouettes
        np.testing.assert_array_equal(np.isfinite(b.t)[fair], True)
        # float32: the shape's data are rounded to float32 (~6e-8 relative) and the hit t too;
        # 2e-5 of the distance covers both at |cos| >= 0.1.
        np.testing.assert_allclose(b.t[fair], a.t[fair], rtol=2e-5, err_msg=f"{e1},{e2}")


# ---- conoids and cylindroids ---------------------------------------------------------------------
RULED = {
    "conoid": ("conoid", {}),
    "conoid-parabola-low-line": ("conoid", dict(curve="parabola", line_height=0.2, width=3.0,
                                                depth=1.5, height=1.3)),
    "conoid-segmental-50deg": ("conoid", dict(arc_angle=50.0, line_height=0.0)),
    "cylindroid": ("cylindroid", {}),
    "cylindroid-ellipses-70deg": ("cylindroid", dict(curve2="ellipse", height2=0.3, arc_angle=70.0)),
    "cylindroid-parabola-serpentine": ("cylindroid", dict(curve="parabola", curve2="serpentine",
                                                          height2=1.5)),
}


def ruled(name):
    kind, kw = RULED[name]
    kw = {**kw, "center": (0.2, -0.1, 0.3), "rotation": ((1, 2, 0.5), 35.0)}
    scene = tr.Scene()
    getattr(scene, "add_" + kind)(**kw)
    return scene, getattr(shapes, kind)(**kw)


@pytest.mark.parametrize("name", list(RULED))
@pytest.mark.parametrize("precision", PRECISIONS)
def test_ruled_hits_on_the_patch(name, precision):
    rng = np.random.default_rng(SEED + list(RULED).index(name))
    scene, patch = ruled(name)
    O, D = rays_at(patch.center + patch.R @ [0, 0, 0.5], rng, 1500, radius=4.0, spread=1.5)
    h = scene.intersect(O, D, precision=precision)
    hit = np.isfinite(h.t)
    assert 0.1 < hit.mean() < 0.9
    P = O[hit] + h.t[hit, None] * D[hit]
    # (u, v) -> S(s, v): the reported point, and the parametric normal (outward: +z of the
    # object frame). float64: 1e-9 (the root in s is refined to ulps; a graze stretches the
    # along-ray error). float32: the data, u, v and t are float32: 1e-4 of the unit size.
    s = (2 * h.u[hit] - 1) * patch.s1
    S = patch.point(s, h.v[hit])
    cos = np.abs(np.einsum("ij,ij->i", h.ng[hit], D[hit]))
    tol = (1e-9 if precision == "float64" else 1e-4) / np.maximum(cos, 1e-3)
    gap = np.linalg.norm(S - P, axis=1)
    assert np.all(gap <= tol), f"{name} {precision}: |S(u,v) - P| up to {gap.max():.2e}"
    n = unit(patch.normal(s, h.v[hit]))
    np.testing.assert_allclose(h.ng[hit], n, atol=1e-9 if precision == "float64" else 2e-4)
    # The patch's own equation z = (1 - v) zA(s) + v zB(s), as a distance (times n_z / |n|).
    res, inside = patch.residual(P)
    nz = np.abs(unit(patch.normal(s, h.v[hit])) @ patch.R[:, 2])
    assert inside.all()
    assert np.abs(res * nz).max() <= (1e-12 if precision == "float64" else 1e-5) / cos.min()


def test_ruled_finds_the_first_crossing():
    """Dense sampling of the patch's equation along each ray: no crossing inside the patch
    before the reported hit (at the sampling's resolution, 8/4000 of the ray)."""
    rng = np.random.default_rng(SEED + 11)
    for name in ["conoid", "cylindroid", "cylindroid-parabola-serpentine"]:
        scene, patch = ruled(name)
        O, D = rays_at(patch.center + patch.R @ [0, 0, 0.5], rng, 300, radius=4.0, spread=1.5)
        h = scene.intersect(O, D)
        tmax = np.where(np.isfinite(h.t), h.t, 8.0) * (1 - 1e-7)
        u = np.linspace(0, 1, 4000)[None, :] * tmax[:, None]
        P = (O[:, None, :] + u[..., None] * D[:, None, :]).reshape(-1, 3)
        res, inside = patch.residual(P)
        res, inside = res.reshape(u.shape), inside.reshape(u.shape)
        change = (np.sign(res[:, 1:]) != np.sign(res[:, :-1])) & inside[:, 1:] & inside[:, :-1]
        bad = np.flatnonzero(change.any(1))
        assert len(bad) == 0, f"{name} seed={SEED + 11}: rays {bad[:5]} cross before their hit"


def test_rays_parallel_to_the_director_plane():
    """d_x = 0 (object frame): the ray meets only the ruling in its own plane x = o_x, a segment
    from (y, z) = (-depth/2, zA) to (depth/2, zB): a 2-D line-segment intersection."""
    rng = np.random.default_rng(SEED + 4)
    for name in ["conoid", "cylindroid", "cylindroid-parabola-serpentine"]:
        kind, kw = RULED[name]
        patch = getattr(shapes, kind)(**kw)
        scene = tr.Scene()
        getattr(scene, "add_" + kind)(**kw)
        n = 400
        x0 = rng.uniform(-0.5 * patch.width, 0.5 * patch.width, n)
        ang = rng.uniform(0, 2 * np.pi, n)
        O = np.stack([x0, 3 * np.cos(ang), 0.5 + 3 * np.sin(ang)], 1)
        T = np.stack([x0, rng.uniform(-1, 1, n), rng.uniform(0, 1.2, n)], 1)
        D = unit(T - O)
        D[:, 0] = 0.0                                   # exactly parallel to the plane x = 0
        h = scene.intersect(O, D)
        X = x0 / patch.xs
        s = X / (1 + np.sqrt(1 - X * X))
        _, _, zA, _, zB, _ = patch.curves(s)
        # 2-D: o + t d = A + v (B - A), A = (-depth/2, zA), B - A = (depth, zB - zA)
        a = np.stack([D[:, 1], D[:, 2]], 1)
        b = np.stack([np.full(n, patch.depth), zB - zA], 1)
        rhs = np.stack([-patch.depth / 2 - O[:, 1], zA - O[:, 2]], 1)
        det = a[:, 0] * (-b[:, 1]) - a[:, 1] * (-b[:, 0])
        t = (rhs[:, 0] * (-b[:, 1]) - rhs[:, 1] * (-b[:, 0])) / det
        v = (a[:, 0] * rhs[:, 1] - a[:, 1] * rhs[:, 0]) / det
        ref = np.where((v >= 0) & (v <= 1) & (t >= 0), t, np.inf)
        edge = (np.abs(v) < 1e-9) | (np.abs(v - 1) < 1e-9)
        np.testing.assert_array_equal(np.isfinite(h.t)[~edge], np.isfinite(ref)[~edge], err_msg=name)
        m = np.isfinite(ref) & ~edge
        # 1e-9: the root in s is exact up to rounding; a steep ruling stretches it a little
        np.testing.assert_allclose(h.t[m], ref[m], rtol=1e-9, err_msg=name)


def test_pluecker_conoid_satisfies_its_cubic():
    """The serpentine conoid is Pluecker's conoid x (y'^2 + z'^2) = 2 h y' z' (docs/shapes.md)."""
    h_, depth = 1.2, 0.9
    kw = dict(center=(0.5, 0.2, -0.3), rotation=((0, 1, 1), 25.0))
    patch = shapes.pluecker_conoid(h=h_, depth=depth, **kw)
    scene = tr.Scene()
    scene.add_conoid(width=2 * h_, depth=depth, height=2 * depth, curve="serpentine",
                     line_height=depth, **kw)
    rng = np.random.default_rng(SEED + 3)
    O, D = rays_at(patch.center + patch.R @ [0, 0, depth], rng, 2000, radius=4, spread=1.2)
    hits = scene.intersect(O, D)
    m = np.isfinite(hits.t)
    assert m.sum() > 200
    p = (O[m] + hits.t[m, None] * D[m] - patch.center) @ patch.R
    x, y, z = p[:, 0], depth / 2 - p[:, 1], p[:, 2] - depth
    # A cubic of unit-size terms: 1e-12 covers the rounding of the hit point.
    np.testing.assert_allclose(x * (y * y + z * z), 2 * h_ * y * z, atol=1e-12)
    # And the rulings span -45..45 degrees: |z'| <= y' on the patch.
    assert np.all(np.abs(z) <= y * (1 + 1e-9) + 1e-12)


@pytest.mark.parametrize("kind", ["superellipsoid", "cylindroid"])
def test_scale_invariance(kind):
    """The same scene scaled by 1e-6 and 1e6 (rays too): t scales with it. float64 to 1e-13
    (the solvers' relative tolerances); float32 to 1e-6 (the data and t rounded to float32)."""
    rng = np.random.default_rng(SEED + 6)
    O = 4 * unit(rng.normal(size=(1000, 3)))
    D = rng.uniform(-1, 1, (1000, 3)) - O

    def scene(sc):
        s = tr.Scene()
        if kind == "superellipsoid":
            s.add_superellipsoid(radii=(sc, 0.7 * sc, 1.2 * sc), e1=0.3, e2=1.5, rotation=((1, 2, 3), 30))
        else:
            s.add_cylindroid(width=2 * sc, depth=2 * sc, height=sc, height2=0.5 * sc,
                             rotation=((1, 2, 3), 30))
        return s
    base = scene(1.0).intersect(O, D)
    fair = np.isfinite(base.t) & (np.abs(np.einsum("ij,ij->i", base.ng, unit(D))) > 0.1)
    for sc in (1e-6, 1e6):
        for precision, rtol in (("float64", 1e-13), ("float32", 1e-6)):
            h = scene(sc).intersect(O * sc, D, precision=precision)
            np.testing.assert_allclose(h.t[fair] / sc, base.t[fair], rtol=rtol,
                                       err_msg=f"{kind} scale {sc} {precision}")


# ---- tessellation -----------------------------------------------------------------------------
def edge_counts(F):
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    return np.unique(E, axis=0, return_counts=True)[1]


def signed_volume(V, F):
    return np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6


def superellipsoid_volume(a, e1, e2):
    """Barr's superellipsoid volume, 2 a1 a2 a3 e1 e2 B(e1/2 + 1, e1) B(e2/2, e2/2)."""
    B = lambda x, y: math.gamma(x) * math.gamma(y) / math.gamma(x + y)      # noqa: E731
    return 2 * np.prod(a) * e1 * e2 * B(e1 / 2 + 1, e1) * B(e2 / 2, e2 / 2)


CLOSED = {
    "sphere": lambda s, n: s.add_sphere((0.2, 0.1, -0.3), 1.3, tessellate=n),
    "box-like": lambda s, n: s.add_superellipsoid(radii=(1, 0.7, 0.5), e1=0.2, e2=0.2,
                                                  rotation=((1, 1, 1), 20), tessellate=n),
    "pinched": lambda s, n: s.add_superellipsoid(radii=(1, 0.7, 0.5), e1=2.5, e2=0.5, tessellate=n),
    "cushion": lambda s, n: s.add_superellipsoid(radii=(1.5, 1, 0.6), e1=0.5, e2=1.5, tessellate=n),
}


@pytest.mark.parametrize("n", [7, 12, 50, 400, 1001, 5000])
def test_triangle_counts_within_15_percent(n):
    for kind in ("sphere", "cushion"):
        s = tr.Scene()
        CLOSED[kind](s, n)
        assert abs(len(s.mesh(0)[1]) - n) <= 0.15 * n, kind
    for method in ("add_conoid", "add_cylindroid"):
        s = tr.Scene()
        getattr(s, method)(tessellate=n)
        assert abs(len(s.mesh(0)[1]) - n) <= 0.15 * n, method
    s = tr.Scene()
    assert len(s.mesh(s.add_sphere(tessellate=400))[1]) == 400        # the paper's sphere
    # below the smallest mesh of the family: that mesh (a triangular bipyramid, a 2-triangle patch)
    assert len(s.mesh(s.add_superellipsoid(tessellate=3))[1]) == 6
    assert len(s.mesh(s.add_conoid(tessellate=1))[1]) == 2


@pytest.mark.parametrize("kind", list(CLOSED))
def test_closed_tessellations_are_watertight_and_outward(kind):
    s = tr.Scene()
    CLOSED[kind](s, 600)
    V, F = s.mesh(0)
    counts = edge_counts(F)
    assert counts.min() == 2 and counts.max() == 2, "every edge shared by exactly two faces"
    assert len(V) - len(counts) + len(F) == 2, "Euler characteristic of a sphere"
    assert len(np.unique(V.round(12), axis=0)) == len(V), "no duplicated vertices (seams, poles)"
    assert signed_volume(V, F) > 0, "outward winding"
    # Rays from an interior point through every vertex, edge midpoint and at random: all hit
    # (the tracer's watertight triangle test on shared vertices), in both precisions.
    c = V.mean(0)
    rand = c + np.random.default_rng(SEED).normal(size=(500, 3))
    targets = np.vstack([V, 0.5 * (V[F[:, 0]] + V[F[:, 1]]), rand])
    for precision in PRECISIONS:
        h = s.intersect(np.broadcast_to(c, targets.shape), targets - c, precision=precision)
        assert np.all(h.geom_id == 0), f"{kind} {precision}: a ray from inside escaped"


def test_tessellated_volumes_converge():
    for n, tol in [(400, 0.05), (6400, 0.004)]:
        s = tr.Scene()
        s.add_sphere(radius=1.0, tessellate=n)
        # chord error ~ 1/N: a 400-triangle sphere has 3.6% less volume than the sphere.
        assert abs(signed_volume(*s.mesh(0)) / (4 * math.pi / 3) - 1) < tol
    for e1, e2 in [(0.5, 1.5), (1.0, 0.3)]:
        s = tr.Scene()
        s.add_superellipsoid(radii=(1.5, 1, 0.6), e1=e1, e2=e2, tessellate=6400)
        ref = superellipsoid_volume((1.5, 1, 0.6), e1, e2)
        assert abs(signed_volume(*s.mesh(0)) / ref - 1) < 0.01


def test_smooth_tessellations_carry_analytic_normals():
    s = tr.Scene()
    gid = s.add_superellipsoid(radii=(1, 0.7, 0.5), e1=0.5, e2=1.5, tessellate=400, smooth=True)
    g = s.geometries[gid]
    assert g.smooth and np.allclose(np.linalg.norm(g.normals, axis=1), 1)
    # vertex normals point outwards: along the radial direction's side
    assert np.all(np.einsum("ij,ij->i", g.normals, g.vertices) > 0)
    s2 = tr.Scene()
    s2.add_conoid(tessellate=100, smooth=True)
    assert np.all(s2.geometries[0].normals[:, 2] > 0)       # the patch's outside is +z


def test_ruled_tessellation_follows_the_patch():
    for method in ("conoid", "cylindroid"):
        patch = getattr(shapes, method)(rotation=((0, 0, 1), 30), center=(1, 2, 0))
        V, F, N = patch.tessellate(400)
        res, inside = patch.residual(V)
        # as a distance (times n_z): the height residual is ill-conditioned at vertical walls
        assert inside.all() and np.abs(res * (N @ patch.R[:, 2])).max() < 1e-12
        # winding: face normals agree with the patch normal S_s x S_v
        fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        assert np.all(np.einsum("ij,ij->i", fn, N[F[:, 0]] + N[F[:, 1]] + N[F[:, 2]]) > 0)


# ---- analytic vs tessellated: convergence ---------------------------------------------------
CONVERGENCE = {
    "sphere": lambda s, n: s.add_sphere((0, 0, 0.3), 1.0, tessellate=n),
    "superellipsoid": lambda s, n: s.add_superellipsoid((0, 0, 0.3), (1, 0.8, 0.7), 0.5, 1.5,
                                                        rotation=((0, 0, 1), 20), tessellate=n),
    "conoid": lambda s, n: s.add_conoid(tessellate=n),
    "cylindroid": lambda s, n: s.add_cylindroid(tessellate=n),
}


@pytest.mark.parametrize("shape", list(CONVERGENCE))
def test_tessellation_converges_at_the_chord_rate(shape):
    # Fraction of camera rays where analytic and tessellated disagree on hit/miss, and the mean
    # |t_analytic - t_mesh| over rays both hit, measured as the experiment measures them.
    Ns = np.array([100, 400, 1600, 6400])
    measured = shapes_convergence.measure(CONVERGENCE[shape], Ns, 160)
    rows = np.array([(r["hit_miss"], r["gap_mean"]) for r in measured])
    # Chord error of a mesh of N triangles ~ h^2 ~ 1/N: the distance gap falls ~4x per 4x N.
    # The fitted slope of log(gap) against log(N) must be -1 within 0.2 (measured -0.93..-1.0).
    slope = np.polyfit(np.log(Ns), np.log(rows[:, 1]), 1)[0]
    assert -1.2 < slope < -0.8, f"{shape}: distance gap slope {slope:.2f}, gaps {rows[:, 1]}"
    # Hit/miss disagreement (the silhouette band, ~ chord error): falls too, by >= 16x over
    # 64x N (its last value is a few rays of the 160^2 grid, so only the overall fall is judged).
    assert np.all(np.diff(rows[:, 0]) < 0) and rows[0, 0] > 16 * rows[-1, 0], rows[:, 0]


# ---- tessellations against Embree ------------------------------------------------------------
@pytest.mark.reference
def test_tessellations_agree_with_embree():
    embree = pytest.importorskip("reference.embree")
    from reference import compare
    rng = np.random.default_rng(SEED + 5)
    builders = {**CLOSED, "conoid": lambda s, n: s.add_conoid(tessellate=n),
                "cylindroid": lambda s, n: s.add_cylindroid(tessellate=n, rotation=((1, 0, 0), 20))}
    for name, add in builders.items():
        s0 = tr.Scene()
        add(s0, 500)
        scene, _ = embree.triangle_scene(s0)             # float32 vertices, as Embree sees them
        V, F = scene.mesh(0)
        O, D = rays_at(V.mean(0), rng, 1500, radius=4.0, spread=1.2)
        if name in CLOSED:                               # and from inside, through vertices
            k = rng.integers(0, len(V), 300)
            O = np.vstack([O, np.broadcast_to(V.mean(0), (300, 3))])
            D = np.vstack([D, V[k] - V.mean(0)])
        O, D = embree.round_rays(O, D)
        ref = embree.intersect(scene, O, D)
        for precision in PRECISIONS:
            ours = scene.intersect(O, D, precision=precision)
            rep = compare.hits(ours, ref, O, D, scene=scene)
            assert rep["ok"], f"{name} {precision} seed={SEED + 5}: {rep}"


# ---- self-intersection: the renderer's offset rule on the new shapes -----------------------------
@pytest.mark.parametrize("precision", PRECISIONS)
def test_spawned_rays_do_not_hit_their_own_surface(precision):
    if not hasattr(tr.Scene, "spawn"):
        pytest.skip("Scene.spawn (the renderer's offset rule) not in this core")
    rng = np.random.default_rng(SEED + 9)
    # Exponents above 2 pinch the shape (not convex), up to the needles and cusps of 5.
    cases = [("superellipsoid", dict(radii=(1, 0.7, 1.3), e1=e1, e2=e2, rotation=((1, 2, 3), 40)),
              max(e1, e2) <= 2)
             for e1, e2 in [(0.1, 0.1), (0.5, 1.5), (1, 1), (2, 2), (5, 1), (1, 5), (5, 5), (4, 0.1), (3.5, 5)]]
    cases += [("conoid", {}, False), ("cylindroid", dict(rotation=((0, 0, 1), 30)), False)]
    for kind, kw, convex in cases:
        s = tr.Scene()
        getattr(s, "add_" + kind)(**kw)
        O, D = rays_at(np.array([0, 0, 0.4]), rng, 1500, radius=4.0, spread=1.0)
        h = s.intersect(O, D, precision=precision)
        m = np.isfinite(h.t)
        O, D, ng, t = O[m], D[m], h.ng[m], h.t[m]
        side = np.sign(np.einsum("ij,ij->i", ng, -D))[:, None]     # the side the ray came from
        n = side * ng
        P = O + t[:, None] * D
        scale = 1.0 + np.abs(P).max(1)
        # Leaving on the ray's side (reflection, shadow rays): the surface must not be hit
        # again near its origin (there it would have the origin's normal; a pinched shape's
        # next lobe can be near, at another angle); a convex shape not at all.
        W = unit(D - 2 * np.einsum("ij,ij->i", D, n)[:, None] * n)
        So = s.spawn(O, D, W, precision=precision)
        h2 = s.intersect(So, W, precision=precision)
        near = (h2.t < 1e-3 * scale) & (np.abs(np.einsum("ij,ij->i", h2.ng, ng)) > 0.99)
        assert not near.any(), f"{kind} {kw} {precision}: {near.sum()} reflected rays re-hit at t~0"
        if convex:
            assert not np.isfinite(h2.t).any(), f"{kind} {kw} {precision}: re-hit a convex shape"
        # Entering (refraction): the origin lies inside, so the next hit of a closed convex
        # shape is an exit (ng . w > 0; an origin left outside would enter again at t ~ 0),
        # and no hit within 3 offsets (|spawned origin - P| / |cos|) of the origin has the
        # origin's normal: a re-hit of the origin's own surface would (near an edge of the
        # e = 2 octahedron the far side, another face, can be as close as float32's offset).
        Win = unit(D - 0.5 * n)
        So = s.spawn(O, D, Win, precision=precision)
        h3 = s.intersect(So, Win, precision=precision)
        tiny = 3 * np.linalg.norm(So - P, axis=1) / np.abs(np.einsum("ij,ij->i", Win, n))
        if convex:
            assert np.isfinite(h3.t).all(), f"{kind} {kw} {precision}: a refracted ray escaped"
            exits = np.einsum("ij,ij->i", h3.ng, Win) > 0
            assert exits.all(), f"{kind} {kw} {precision}: {np.sum(~exits)} origins left outside"
        same_face = np.einsum("ij,ij->i", h3.ng, ng) > 0.99
        assert not np.any((h3.t < tiny) & same_face), \
            f"{kind} {kw} {precision}: refracted ray re-hit its own surface at t~0"


@pytest.mark.parametrize("precision", PRECISIONS)
def test_render_has_no_shadow_acne(precision):
    """A point light at the eye lights every visible point that faces it; the rendered radiance
    must be rho/pi I cos/r^2 there (no self-shadowing speckles). Convex superellipsoids and a
    conoid (its rulings never shadow the view line back to the eye)."""
    s = tr.Scene()
    rho = 0.8
    s.add_superellipsoid((-1.4, 0, 0), (0.8, 0.8, 0.8), 0.2, 0.2, rotation=((1, 1, 0), 25),
                         material=tr.Diffuse((rho,) * 3))
    s.add_superellipsoid((0.4, 0, 0.1), (0.6, 0.9, 0.7), 0.6, 1.8, material=tr.Diffuse((rho,) * 3))
    s.add_conoid((1.8, 0, -0.6), width=1.6, depth=1.2, height=1.0, rotation=((0, 0, 1), 30),
                 material=tr.Diffuse((rho,) * 3))
    cam = tr.Camera((0.3, -6.0, 2.0), (0.2, 0, 0), (0, 0, 1), 38)
    I = 40.0
    s.add_point_light(cam.origin, (I, I, I))
    W, H = 120, 80
    img = tr.render(s, cam, W, H, spp=1, max_depth=0, precision=precision, progress=False)
    O, D = cam.rays(W, H)
    O, D = O.reshape(-1, 3), D.reshape(-1, 3)
    h = s.intersect(O, D, precision="float64")
    hit = np.isfinite(h.t)
    r = h.t[hit]
    cos = np.abs(np.einsum("ij,ij->i", h.ng[hit], D[hit]))
    expected = np.zeros(len(O))
    expected[hit] = rho / np.pi * I * cos / r ** 2
    got = img[..., 0].reshape(-1).astype(np.float64)
    fair = hit & (np.abs(np.einsum("ij,ij->i", h.ng, D)) > 0.05)   # off the silhouettes
    # float32 image and float32 geometry: 1e-3 relative; acne would be a value of 0.
    np.testing.assert_allclose(got[fair], expected[fair], rtol=2e-3,
                               err_msg=f"{precision}: shadow acne or wrong shading")


# ---- API -------------------------------------------------------------------------------------------
def test_every_shape_has_unit_defaults():
    s = tr.Scene()
    ids = [s.add_superellipsoid(), s.add_conoid(), s.add_cylindroid(), s.add_sphere()]
    assert ids == [0, 1, 2, 3]
    assert [g.kind for g in s.geometries] == ["superellipsoid", "conoid", "cylindroid", "sphere"]
    lo, hi = s.bounds()
    np.testing.assert_allclose(lo, [-1, -1, -1], atol=1e-6)
    np.testing.assert_allclose(hi, [1, 1, 1], atol=1e-6)
    h = s.intersect([[0.1, 0.2, 5.0]], [[0, 0, -1]])
    assert h.geom_id[0] >= 0 and h.prim_id[0] == 0
    np.testing.assert_allclose(np.linalg.norm(h.ng[0]), 1, rtol=1e-12)


def test_rotation_forms_agree():
    rng = np.random.default_rng(SEED + 2)
    axis, deg = np.array([1.0, -2.0, 0.5]), 33.0
    R = shapes.rotation_matrix((axis, deg))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(R @ unit(axis), unit(axis), atol=1e-14)
    O, D = rays_at(np.zeros(3), rng, 500)
    a, b = tr.Scene(), tr.Scene()
    a.add_superellipsoid(radii=(1, 0.5, 0.8), e1=0.4, e2=1.2, rotation=(axis, deg))
    b.add_superellipsoid(radii=(1, 0.5, 0.8), e1=0.4, e2=1.2, rotation=R.round(5))   # typed matrix
    ha, hb = a.intersect(O, D), b.intersect(O, D)
    ok = np.isfinite(ha.t) & (np.abs(np.einsum("ij,ij->i", ha.ng, D)) > 0.1)
    np.testing.assert_allclose(hb.t[ok], ha.t[ok], rtol=1e-4)     # the 5 typed decimals


@pytest.mark.parametrize("call, fragment", [
    (lambda s: s.add_superellipsoid(e1=0), "e1"),
    (lambda s: s.add_superellipsoid(e2=9.0), "e2 must be in"),
    (lambda s: s.add_superellipsoid(radii=(1, -1, 1)), "radii"),
    (lambda s: s.add_superellipsoid(rotation=np.diag([1, 1, -1])), "rotation"),
    (lambda s: s.add_superellipsoid(rotation=[[1, 2, 3]]), "rotation"),
    (lambda s: s.add_conoid(width=0), "width"),
    (lambda s: s.add_conoid(curve="circle"), "curve"),
    (lambda s: s.add_cylindroid(curve2="line"), "curve2"),
    (lambda s: s.add_cylindroid(arc_angle=120), "arc_angle"),
    (lambda s: s.add_sphere(tessellate=0), "tessellate"),
    (lambda s: s.add_sphere(tessellate=2.5), "tessellate"),
    (lambda s: s.add_conoid(tessellate="many"), "tessellate"),
])
def test_bad_arguments_name_themselves(call, fragment):
    with pytest.raises(ValueError, match=fragment):
        call(tr.Scene())


def test_mesh_of_a_tessellation_and_not_of_an_analytic_shape():
    s = tr.Scene()
    gid = s.add_superellipsoid(tessellate=100)
    V, F = s.mesh(gid)
    assert V.shape[1] == 3 and F.shape == (100, 3)
    with pytest.raises(ValueError, match="not a triangle mesh"):
        s.mesh(s.add_superellipsoid())


def test_paper_scene_both_ways():
    for tess in (None, 200):
        scene, camera = shapes.paper_scene(tessellate=tess)
        kinds = [g.kind for g in scene.geometries]
        if tess is None:
            assert kinds.count("superellipsoid") == 6 and "conoid" in kinds and "cylindroid" in kinds
        else:
            assert set(kinds) == {"mesh"} and len(kinds) == 9
        img = tr.render(scene, camera, 40, 30, progress=False)
        assert np.isfinite(img).all() and img.max() > 0


def test_paper_scene_file_is_the_same_scene(tmp_path):
    sceneio = pytest.importorskip("tracer.sceneio")
    if "superellipsoids" not in sceneio.SHAPES:
        pytest.skip("the scene-file sections of tracer.shapes are not registered in sceneio")
    for tess in (None, 300):
        path = tmp_path / "paper.toml"
        path.write_text(shapes.paper_scene_toml(tess))
        a, cam_a, _ = sceneio.load_scene(path)
        b, cam_b = shapes.paper_scene(tess)
        assert cam_a == cam_b
        assert [g.kind for g in a.geometries] == [g.kind for g in b.geometries]
        for ga, gb in zip(a.geometries, b.geometries):
            assert ga.material == gb.material
            np.testing.assert_allclose(ga.params, gb.params, atol=1e-12)
            if ga.vertices is not None:
                np.testing.assert_allclose(ga.vertices, gb.vertices, atol=1e-12)
        np.testing.assert_allclose([p for p, _ in a.lights], [p for p, _ in b.lights])

"""The tracer core against closed forms, its own rules and bad input (issue 2)."""
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import tracer as tr
from util import icosphere, random_scene, unit

PRECISIONS = ["float32", "float64"]
ACCELS = tr.accelerators()


# ---- closed forms ----------------------------------------------------------------------------
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("accel", ACCELS)
def test_sphere_grid_against_analytic_answer(accel, precision):
    c, r, z0 = np.array([0.3, -0.2, 0.1]), 0.7, 5.0
    s = tr.Scene()
    s.add_sphere(c, r)
    xs = np.linspace(-1, 1, 41)
    X, Y = np.meshgrid(xs, xs)
    O = np.stack([c[0] + X.ravel(), c[1] + Y.ravel(), np.full(X.size, z0)], axis=1)
    D = np.tile([0.0, 0.0, -2.0], (len(O), 1))    # not unit: t is in units of |D|
    h = s.intersect(O, D, accel=accel, precision=precision)
    rho2 = X.ravel() ** 2 + Y.ravel() ** 2
    inside = rho2 < r * r * (1 - 1e-6)             # away from the silhouette, where rounding decides
    outside = rho2 > r * r * (1 + 1e-6)
    assert np.all(h.geom_id[inside] == 0) and np.all(h.geom_id[outside] == -1)
    t_exact = (z0 - c[2] - np.sqrt(r * r - rho2[inside])) / 2.0
    # Tolerance: a few ulps of the distance in float64; float32 rounds the inputs (1e-7 relative).
    rtol = 1e-12 if precision == "float64" else 2e-6
    np.testing.assert_allclose(h.t[inside], t_exact, rtol=rtol)
    P = O[inside] + h.t[inside, None] * D[inside]
    np.testing.assert_allclose(h.ng[inside], (P - c) / r, atol=10 * rtol)


def test_triangle_hit_fields_follow_embree():
    # P = (1-u-v) v0 + u v1 + v v2 and ng = cross(v1 - v0, v2 - v0), as Embree returns them.
    V = np.array([[1, 2, 3], [4, 2, 3.5], [1.5, 6, 2]], float)
    s = tr.Scene()
    s.add_mesh(V, [[0, 1, 2]])
    w = np.array([0.25, 0.35, 0.4])
    P = w @ V
    O = P + np.array([0.3, -0.2, 5.0])
    h = s.intersect(O[None], (P - O)[None], accel="brute")
    np.testing.assert_allclose([h.u[0], h.v[0], h.t[0]], [0.35, 0.4, 1.0], rtol=1e-12)
    np.testing.assert_allclose(h.ng[0], [-2.0, 3.25, 12.0], rtol=1e-12)
    assert h.prim_id[0] == 0 and h.geom_id[0] == 0


@pytest.mark.parametrize("precision", PRECISIONS)
def test_diffuse_plane_under_point_light(precision):
    rho, I, h_light = 0.6, 7.0, 2.0
    s = tr.Scene()
    s.add_mesh([[-10, -10, 0], [10, -10, 0], [10, 10, 0], [-10, 10, 0]], [[0, 1, 2], [0, 2, 3]],
               material=tr.Diffuse(rho))
    light = np.array([0.4, -0.3, h_light])
    s.add_point_light(light, I)
    cam = tr.Camera((0, -3, 4), (0, 0, 0), (0, 0, 1), 50)
    img = tr.render(s, cam, 48, 36, precision=precision)
    O, D = cam.rays(48, 36)
    O, D = O.reshape(-1, 3), D.reshape(-1, 3)
    t = -O[:, 2] / D[:, 2]
    P = O + t[:, None] * D
    L = light - P
    r2 = np.sum(L * L, axis=1)
    expected = rho / np.pi * I * (L[:, 2] / np.sqrt(r2)) / r2
    # Output is float32; float32 geometry moves hit points by ~1e-7 relative.
    rtol = 1e-6 if precision == "float64" else 1e-5
    np.testing.assert_allclose(img[..., 0].ravel(), expected, rtol=rtol)


@pytest.mark.parametrize("precision", PRECISIONS)
def test_whitted_furnace(precision):
    # A point light of intensity pi at the centre of a unit sphere of albedo 0.5: every wall
    # point has radiance 0.5/pi * pi * 1 / 1 = 0.5 (pbrt-v3's analytic scene, direct only).
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1.0, material=tr.Diffuse(0.5))
    s.add_point_light((0, 0, 0), np.pi)
    cam = tr.Camera((0.1, 0.2, 0.3), (0, 0, -1), (0, 1, 0), 70)
    img = tr.render(s, cam, 32, 24, spp=4, precision=precision)
    # 1e-6: the float32 output's rounding; float32 geometry moves the wall by ~1e-7.
    np.testing.assert_allclose(img, 0.5, atol=1e-6 if precision == "float64" else 2e-6)


@pytest.mark.parametrize("precision", PRECISIONS)
def test_furnace_of_flat_facets(precision):
    # The same furnace tessellated: L = 0.5 cos / r^2 at each facet point (r = |P| < 1).
    V, F = icosphere(level=3)
    s = tr.Scene()
    s.add_mesh(V, F, material=tr.Diffuse(0.5))
    s.add_point_light((0, 0, 0), np.pi)
    cam = tr.Camera((0.1, 0.2, 0.3), (0, 0, -1), (0, 1, 0), 70)
    img = tr.render(s, cam, 32, 24, precision=precision)
    O, D = (a.reshape(-1, 3) for a in cam.rays(32, 24))
    h = s.intersect(O, D)
    P = O + h.t[:, None] * D
    r = np.linalg.norm(P, axis=1)
    cos = np.abs(np.sum(unit(h.ng) * P, axis=1)) / r
    rtol = 1e-6 if precision == "float64" else 1e-5
    np.testing.assert_allclose(img[..., 2].ravel(), 0.5 * cos / r ** 2, rtol=rtol)


def _fresnel(cos_i, eta):
    """Textbook unpolarised Fresnel reflectance, air -> medium of index eta."""
    sin_t = np.sqrt(1 - cos_i ** 2) / eta
    cos_t = np.sqrt(1 - sin_t ** 2)
    rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (rs ** 2 + rp ** 2), cos_t


def _floor_radiance(P, light, I, rho):
    L = light - P
    r2 = np.sum(L * L, axis=-1)
    return rho / np.pi * I * (L[..., 2] / np.sqrt(r2)) / r2


@pytest.mark.parametrize("precision", PRECISIONS)
def test_mirror_reflects_with_its_reflectance(precision):
    # Floor z = 0 lit from above; a vertical mirror x = 1 facing -x; the camera sees the floor
    # in the mirror: pixel = k_r * L_floor(reflected hit point).
    k_r, rho, I = 0.7, 0.5, 10.0
    light = np.array([0.0, 0.0, 2.0])
    s = tr.Scene()
    s.add_mesh([[-10, -10, 0], [10, -10, 0], [10, 10, 0], [-10, 10, 0]], [[0, 1, 2], [0, 2, 3]],
               material=tr.Diffuse(rho))
    s.add_mesh([[1, -5, 0.01], [1, 5, 0.01], [1, 5, 5], [1, -5, 5]], [[0, 2, 1], [0, 3, 2]],
               material=tr.Mirror(k_r))
    s.add_point_light(light, I)
    cam = tr.Camera((-1, 0, 1.0), (1, 0, 0.4), (0, 0, 1), 20)
    img = tr.render(s, cam, 16, 12, precision=precision, max_depth=1)
    O, D = (a.reshape(-1, 3) for a in cam.rays(16, 12))
    t = (1 - O[:, 0]) / D[:, 0]
    M = O + t[:, None] * D
    R = D * np.array([-1, 1, 1])
    tf = -M[:, 2] / R[:, 2]
    P = M + tf[:, None] * R
    expected = k_r * _floor_radiance(P, light, I, rho)
    ok = (M[:, 2] > 0.02) & (R[:, 2] < 0)
    assert ok.sum() > 100
    rtol = 1e-6 if precision == "float64" else 2e-5
    np.testing.assert_allclose(img[..., 0].ravel()[ok], expected[ok], rtol=rtol)


@pytest.mark.parametrize("precision", PRECISIONS)
def test_glass_interface_gives_fresnel_transmission(precision):
    # Camera above a glass plane z = 1 (an open sheet, so rays stay in the glass), a lit floor at
    # z = 0 below it, the light between them. pixel = (1 - R) / eta^2 * L_floor(refracted hit):
    # the reflected ray sees nothing, and radiance entering glass is scaled by 1/eta^2.
    eta, rho, I = 1.5, 0.8, 3.0
    light = np.array([0.2, 0.1, 0.5])
    s = tr.Scene()
    s.add_mesh([[-20, -20, 0], [20, -20, 0], [20, 20, 0], [-20, 20, 0]], [[0, 1, 2], [0, 2, 3]],
               material=tr.Diffuse(rho))
    s.add_mesh([[-20, -20, 1], [20, -20, 1], [20, 20, 1], [-20, 20, 1]], [[0, 1, 2], [0, 2, 3]],
               material=tr.Glass(eta))
    s.add_point_light(light, I)
    cam = tr.Camera((0, -2, 3), (0, 0, 0), (0, 0, 1), 40)
    img = tr.render(s, cam, 24, 18, precision=precision, max_depth=1)
    O, D = (a.reshape(-1, 3) for a in cam.rays(24, 18))
    t = (1 - O[:, 2]) / D[:, 2]
    G = O + t[:, None] * D
    cos_i = -D[:, 2]
    R, cos_t = _fresnel(cos_i, eta)
    T = D / eta + np.array([0, 0, 1.0]) * (cos_i / eta - cos_t)[:, None]   # Snell, normal +z
    tf = -G[:, 2] / T[:, 2]
    P = G + tf[:, None] * T
    expected = (1 - R) / eta ** 2 * _floor_radiance(P, light, I, rho)
    # float32: the spawn offset on a 40-unit sheet is ~3e-5 (it scales with the coordinates),
    # which moves the refracted ray and the floor point it sees.
    rtol = 1e-6 if precision == "float64" else 2e-4
    np.testing.assert_allclose(img[..., 1].ravel(), expected, rtol=rtol)


def test_glass_of_ior_one_is_invisible():
    s = tr.Scene()
    s.add_mesh([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]], [[0, 1, 2], [0, 2, 3]])
    s.add_point_light((0, 0, 3), 10)
    cam = tr.Camera((0, -3, 3), (0, 0, 0), (0, 0, 1), 40)
    plain = tr.render(s, cam, 24, 18)
    s.add_sphere((0, 0, 1.5), 0.5, material=tr.Glass(1.0))
    # Glass casts shadows (opaque to shadow rays, as in Mitsuba): compare only unshadowed pixels,
    # which see the floor through the sphere exactly as without it.
    seen = tr.render(s, cam, 24, 18, max_depth=4)
    O, D = (a.reshape(-1, 3) for a in cam.rays(24, 18))
    t = -O[:, 2] / D[:, 2]
    P = O + t[:, None] * D
    to_light = unit(np.array([0, 0, 3.0]) - P)
    blocked = s.occluded(P + 1e-6 * np.array([0, 0, 1.0]), to_light, tfar=10)
    lit = ~blocked
    np.testing.assert_allclose(seen.reshape(-1, 3)[lit], plain.reshape(-1, 3)[lit], rtol=1e-6)


# ---- re-intersection -------------------------------------------------------------------------
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("scale", [1e-4, 1e-2, 1.0, 1e2, 1e4])
def test_spawned_rays_do_not_rehit_their_surface(scale, precision):
    # Rays spawned from hits (shadow, reflected, refracted) under the renderer's offset rule
    # never hit their own primitive at the spawn point. "At the spawn point" = within 1e-3 of
    # the scene size: a legitimate re-hit of a closed shape is at least a chord away.
    seed = int(np.log10(scale) + 10)
    s = random_scene(seed, scale=scale)
    rng = np.random.default_rng(seed)
    n = 4000
    O = scale * np.concatenate([unit(rng.normal(size=(n // 2, 3))) * 4, rng.uniform(-1, 1, (n // 2, 3))])
    D = unit(scale * rng.uniform(-1, 1, (n, 3)) - O)
    h = s.intersect(O, D, precision=precision)
    ok = h.geom_id >= 0
    O, D = O[ok], D[ok]
    h = s.intersect(O, D, precision=precision)
    ng = unit(h.ng)
    facing = np.where(np.sum(ng * D, axis=1, keepdims=True) < 0, ng, -ng)   # towards the ray
    reflect = D - 2 * np.sum(D * facing, axis=1, keepdims=True) * facing
    refract = unit(D - 0.3 * facing)                                          # into the surface
    light = unit(facing + rng.normal(scale=0.5, size=facing.shape))
    light = np.where(np.sum(light * facing, axis=1, keepdims=True) > 0, light, facing)
    for name, W in (("shadow", light), ("reflected", reflect), ("refracted", refract)):
        S = s.spawn(O, D, W, precision=precision)
        h2 = s.intersect(S, W, precision=precision)
        same = (h2.geom_id == h.geom_id) & (h2.prim_id == h.prim_id) & (h2.t < 1e-3 * scale)
        bad = np.flatnonzero(same)
        assert bad.size == 0, (f"scale {scale} {precision} seed {seed}: {bad.size} {name} rays "
                               f"re-hit their surface, first ray index {bad[:3].tolist()}, "
                               f"t = {h2.t[bad[:3]].tolist()}")


# ---- determinism -------------------------------------------------------------------------------
@pytest.mark.parametrize("precision", PRECISIONS)
def test_results_do_not_depend_on_thread_count(precision):
    s = random_scene(5)
    s.add_point_light((0, 3, 3), 20)
    s.add_sphere((0.5, 0.5, 0.5), 0.3, material=tr.Glass(1.5))
    s.add_sphere((-0.5, 0.5, 0.5), 0.3, material=tr.Mirror(0.9))
    cam = tr.Camera((0, 1, 5), (0, 0, 0), (0, 1, 0), 45)
    a = tr.render(s, cam, 64, 48, spp=4, threads=1, precision=precision)
    b = tr.render(s, cam, 64, 48, spp=4, threads=2, precision=precision)
    c = tr.render(s, cam, 64, 48, spp=4, threads=2, precision=precision)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(b, c)
    rng = np.random.default_rng(0)
    O, D = rng.uniform(-3, 3, (20000, 3)), rng.normal(size=(20000, 3))
    for accel in ACCELS:
        h1 = s.intersect(O, D, accel=accel, threads=1, precision=precision)
        h2 = s.intersect(O, D, accel=accel, threads=2, precision=precision)
        for f in ("t", "geom_id", "prim_id", "u", "v", "ng"):
            np.testing.assert_array_equal(getattr(h1, f), getattr(h2, f), err_msg=f"{accel} {f}")


# ---- API rules -----------------------------------------------------------------------------------
def test_hit_interval_is_inclusive_and_t_scales_with_direction_length():
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1.0)
    O = np.array([[0, 0, 3.0]])
    for length in (1e-20, 1e-3, 1.0, 1e3, 1e20):
        h = s.intersect(O, [[0, 0, -length]])
        np.testing.assert_allclose(h.t, 2.0 / length, rtol=1e-14)
    assert s.intersect(O, [[0, 0, -1.0]], tfar=2.0).geom_id[0] == 0        # t == tfar counts
    assert s.intersect(O, [[0, 0, -1.0]], tnear=2.0).t[0] == 2.0            # t == tnear counts
    assert s.intersect(O, [[0, 0, -1.0]], tnear=2.0 + 1e-12).t[0] == pytest.approx(4.0)
    assert s.intersect(O, [[0, 0, -1.0]], tfar=1.999).geom_id[0] == -1
    assert s.occluded(O, [[0, 0, -1.0]], tfar=2.0)[0]
    assert not s.occluded(O, [[0, 0, -1.0]], tfar=1.999)[0]


def test_bad_rays_are_misses():
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1.0)
    O = np.array([[0, 0, 3.0], [np.nan, 0, 3], [0, 0, np.inf], [0, 0, 3], [0, 0, 3], [0, 0, 3]])
    D = np.array([[0, 0, -1.0], [0, 0, -1], [0, 0, -1], [np.nan, 0, -1], [0, 0, 0], [0, -np.inf, 0]])
    for accel in ACCELS:
        for precision in PRECISIONS:
            h = s.intersect(O, D, accel=accel, precision=precision)
            np.testing.assert_array_equal(h.geom_id, [0, -1, -1, -1, -1, -1])
            assert np.all(np.isinf(h.t[1:]))
            np.testing.assert_array_equal(s.occluded(O, D, accel=accel, precision=precision),
                                          [True, False, False, False, False, False])


def test_empty_scene_gives_misses_and_a_black_image():
    s = tr.Scene()
    h = s.intersect([[0, 0, 0]], [[0, 0, 1]])
    assert h.geom_id[0] == -1 and np.isinf(h.t[0])
    for accel in ACCELS:
        img = tr.render(s, tr.Camera(), 8, 6, accel=accel)
        assert img.shape == (6, 8, 3) and img.dtype == np.float32 and not img.any()
    s.add_point_light((0, 0, 0), 1)
    assert not tr.render(s, tr.Camera(), 8, 6).any()


def test_build_returns_statistics_and_structures_are_cached():
    s = random_scene(1)
    st = s.build("bvh", leaf_size=2)
    assert st["nodes"] >= 1 and st["leaves"] >= 1 and st["memory"] > 0 and st["time"] >= 0
    cap = s._accel("bvh", 64, {"leaf_size": 2})
    assert s._accel("bvh", 64, {"leaf_size": 2}) is cap      # reused until the scene changes
    s.add_sphere((5, 5, 5), 1)
    assert s._accel("bvh", 64, {"leaf_size": 2}) is not cap
    h = s.intersect([[5, 5, 10]], [[0, 0, -1]], leaf_size=2)
    assert h.geom_id[0] == len(s.geometries) - 1


def test_float32_and_float64_agree_on_a_scene():
    s = random_scene(3)
    rng = np.random.default_rng(3)
    O, D = rng.uniform(-3, 3, (5000, 3)), rng.normal(size=(5000, 3))
    a = s.intersect(O, D, precision="float32")
    b = s.intersect(O, D, precision="float64")
    agree = np.mean(a.geom_id == b.geom_id)
    assert agree > 0.999, f"float32/float64 disagree on {1 - agree:.2%} of rays"
    k = (a.geom_id >= 0) & (a.geom_id == b.geom_id)
    np.testing.assert_allclose(a.t[k], b.t[k], rtol=1e-4)


# ---- bad input --------------------------------------------------------------------------------------
@pytest.mark.parametrize("call, match", [
    (lambda s: s.add_mesh(np.zeros((3, 2)), [[0, 1, 2]]), "vertices"),
    (lambda s: s.add_mesh([[0, 0, 0], [1, 0, 0], [0, np.nan, 0]], [[0, 1, 2]]), "vertices"),
    (lambda s: s.add_mesh([[0, 0, 0], [1, 0, 0], [0, np.inf, 0]], [[0, 1, 2]]), "vertices"),
    (lambda s: s.add_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 3]]), "faces"),
    (lambda s: s.add_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, -1, 2]]), "faces"),
    (lambda s: s.add_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1]]), "faces"),
    (lambda s: s.add_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1.5, 2]]), "faces"),
    (lambda s: s.add_sphere((0, 0, 0), -1.0), "radius"),
    (lambda s: s.add_sphere((0, 0, 0), np.nan), "radius"),
    (lambda s: s.add_sphere((0, np.nan, 0), 1.0), "center"),
    (lambda s: s.add_sphere((0, 0), 1.0), "center"),
    (lambda s: s.add_point_light((0, 0, 0), (1, -1, 1)), "intensity"),
    (lambda s: s.add_sphere((0, 0, 0), 1.0, material="red"), "material"),
    (lambda s: s.intersect(np.zeros((4, 2)), np.zeros((4, 3))), "origins"),
    (lambda s: s.intersect(np.zeros((4, 3)), np.zeros((5, 3))), "directions"),
    (lambda s: s.intersect(np.zeros((4, 3)), np.zeros((4, 3)), tfar=np.ones(3)), "tfar"),
    (lambda s: s.intersect(np.zeros((1, 3)), np.ones((1, 3)), accel="no such accelerator"), "valid: brute"),
    (lambda s: s.intersect(np.zeros((1, 3)), np.ones((1, 3)), leaf_sise=2), "valid: leaf_size"),
    (lambda s: s.intersect(np.zeros((1, 3)), np.ones((1, 3)), leaf_size=0), "leaf_size"),
    (lambda s: s.intersect(np.zeros((1, 3)), np.ones((1, 3)), precision="float16"), "precision"),
    (lambda s: s.intersect(np.zeros((1, 3)), np.ones((1, 3)), threads=0), "threads"),
    (lambda s: tr.render(s, tr.Camera(), 8, 6, spp=2), "spp"),
    (lambda s: tr.render(s, tr.Camera(), 0, 6), "width"),
    (lambda s: tr.Camera(fov=0), "fov"),
    (lambda s: tr.Glass(-1.0), "ior"),
    (lambda s: tr.Diffuse((1, 2)), "albedo"),
])
def test_bad_input_raises_value_error_naming_the_argument(call, match):
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1.0)
    with pytest.raises(ValueError, match=match):
        call(s)


def test_crash_prone_input_in_a_subprocess():
    # Huge, tiny, non-contiguous and oddly typed arrays must not bring the process down.
    code = textwrap.dedent("""
        import numpy as np, tracer as tr
        s = tr.Scene()
        s.add_mesh(np.asfortranarray(np.random.rand(50, 3)), np.random.randint(0, 50, (80, 3)).astype(np.uint16))
        s.add_sphere((1e300, 0, 0), 1e300)
        s.add_sphere((0, 0, 0), 1e-300)
        rng = np.random.default_rng(0)
        vals = np.array([0.0, -0.0, 1e-320, 1e308, -1e308, np.inf, -np.inf, np.nan, 1.0])
        O = rng.choice(vals, (5000, 3)); D = rng.choice(vals, (5000, 3))
        for acc in tr.accelerators():
            for p in ("float32", "float64"):
                h = s.intersect(O[:, ::1], D.astype(np.float32), accel=acc, precision=p)
                assert np.all((h.geom_id >= 0) | np.isinf(h.t))
                s.occluded(O, D, accel=acc, precision=p, tnear=rng.choice(vals, 5000), tfar=rng.choice(vals, 5000))
        tr.render(s, tr.Camera(), 16, 12)
        print("ok")
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "ok" in r.stdout, f"rc={r.returncode}\n{r.stderr[-2000:]}"


def test_adaptive_depth_control_bounds_the_ray_tree():
    # A glass sphere in a closed mirror box: every glass hit splits the ray in two, so the full
    # tree at max_depth 50 is astronomically large. With min_weight the render ends, stays
    # finite, and pruned branches are counted.
    V, F = icosphere(level=1, radius=3.0)
    s = tr.Scene()
    s.add_mesh(V, F, material=tr.Mirror(0.9))
    s.add_sphere((0, 0, 0), 1.0, material=tr.Glass(1.5))
    s.add_sphere((1.5, 1.0, 0), 0.4, material=tr.Diffuse(0.7))
    s.add_point_light((-1.5, 1.5, 1.0), 5.0)
    cam = tr.Camera((0, 0, 2.5), (0, 0, 0), (0, 1, 0), 60)
    st = {}
    img = tr.render(s, cam, 24, 18, max_depth=50, min_weight=1e-3, stats=st)
    assert np.all(np.isfinite(img)) and st["pruned"] > 0
    # Each branch cut could have added at most min_weight times the radiance it carries: the
    # default cut (1e-4) stays within 1e-3 of the whole tree at depth 5.
    full = tr.render(s, cam, 24, 18, max_depth=5, min_weight=0.0)
    cut = tr.render(s, cam, 24, 18, max_depth=5)
    assert np.max(np.abs(full - cut)) < 1e-3

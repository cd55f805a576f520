"""reference.mitsuba: closed-form scenes, the variant choice and its fallback, and the tracer's
image of every shipped scene against Mitsuba's.

Tolerances: Mitsuba computes in float32, so closed-form radiance is matched to a relative 1e-4
(~1000 float32 ulps: hit point, distance and cosine each carry a few ulps of error, which the
1/r^2 and cos amplify by a small factor). Shipped scenes: CIEDE2000 mean <= 0.1 and 99th
percentile <= 1.0 at 64x48, 4 spp (reference.check.TOLERANCES gives the reasons).
"""
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import tracer as tr
from reference import check, compare
from tracer import cli

pytestmark = pytest.mark.reference

ROOT = Path(__file__).resolve().parents[1]
SCENES = sorted((ROOT / "experiments" / "scenes").glob("*.toml"))
CHECK_SCENE = ROOT / "experiments" / "scenes" / "six_spheres.toml"   # spheres and meshes only
W, H, SPP = 64, 48, 4


def _in_ci():
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


@pytest.fixture(scope="module")
def ref_mitsuba():
    pytest.importorskip("mitsuba")
    pytest.importorskip("drjit")
    from reference import mitsuba
    mitsuba.variant()
    return mitsuba


def _plane(y, half, normal_up=True):
    V = np.array([[-half, y, -half], [half, y, -half], [half, y, half], [-half, y, half]], float)
    F = np.array([[0, 2, 1], [0, 3, 2]] if normal_up else [[0, 1, 2], [0, 2, 3]])
    return V, F


def _lambert(P, n, albedo, lights):
    """Direct Lambert radiance at points P (k, 3) with unit normals n facing the viewer."""
    L = np.zeros((len(P), 3))
    for pos, inten in lights:
        r = np.asarray(pos) - P
        d2 = np.einsum("ij,ij->i", r, r)
        cos = np.einsum("ij,ij->i", r, n) / np.sqrt(d2)
        L += np.asarray(albedo) / np.pi * np.asarray(inten) * (np.maximum(cos, 0) / d2)[:, None]
    return L


# ---- the adapter on its own ---------------------------------------------------------------------
def test_variant_is_chosen_and_reported(ref_mitsuba):
    info = ref_mitsuba.info()
    assert info["variant"] in ("llvm_ad_rgb", "scalar_rgb") and info["reason"]
    assert info["integrator"] == ("whitted_wf" if info["variant"] == "llvm_ad_rgb" else "whitted")
    if _in_ci():   # .ci/run installs libllvm19: CI must exercise the fast path
        assert info["variant"] == "llvm_ad_rgb", info


def test_diffuse_plane_under_point_lights(ref_mitsuba):
    # Looking steeply down at a plane larger than the view (but small enough that float32
    # vertices keep the hit points exact to ~1e-6): every sample hits it at y = 0.
    # A second light below the plane adds nothing (the viewer's side is dark for it).
    albedo = (0.8, 0.5, 0.3)
    lights = [((0.3, 2.0, 0.5), (10.0, 20.0, 30.0)), ((-1.0, 1.0, -0.5), (4.0, 4.0, 4.0))]
    below = ((0.0, -1.0, 0.0), (50.0, 50.0, 50.0))
    scene = tr.Scene()
    scene.add_mesh(*_plane(0.0, 50.0), material=tr.Diffuse(albedo))
    for p, i in lights + [below]:
        scene.add_point_light(p, i)
    cam = tr.Camera((0.2, 4.0, 1.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 40.0)
    img = ref_mitsuba.render(scene, cam, W, H, spp=SPP, max_depth=3)
    O, D = cam.rays(W, H, SPP)
    t = -O[..., 1] / D[..., 1]
    P = (O + t[..., None] * D).reshape(-1, 3)
    expect = _lambert(P, np.tile([0.0, 1.0, 0.0], (len(P), 1)), albedo, lights)
    expect = expect.reshape(H, W, SPP, 3).mean(axis=2)
    np.testing.assert_allclose(img, expect, rtol=1e-4, atol=1e-7)


def test_furnace_point_light_at_the_centre_of_a_sphere(ref_mitsuba):
    # A point light of intensity pi at the centre of a unit sphere of albedo 0.5: every inner
    # point has r = 1, cos = 1, so L = 0.5/pi * pi = 0.5 in every pixel, whatever the view.
    scene = tr.Scene()
    scene.add_sphere((0.0, 0.0, 0.0), 1.0, material=tr.Diffuse(0.5))
    scene.add_point_light((0.0, 0.0, 0.0), np.pi)
    cam = tr.Camera((0.2, -0.1, 0.3), (1.0, 0.5, -2.0), (0.0, 1.0, 0.0), 70.0)
    img = ref_mitsuba.render(scene, cam, W, H, spp=SPP, max_depth=5)
    np.testing.assert_allclose(img, 0.5, rtol=1e-4)


def test_mirror_reflects_a_lit_ceiling(ref_mitsuba):
    # Mirror floor at y = 0 (reflectance k), diffuse ceiling at y = 5 facing down, light between.
    # The camera looks down at the mirror: pixel = k * Lambert radiance of the reflected hit.
    k, albedo = (0.6, 0.7, 0.8), (0.9, 0.8, 0.7)
    lights = [((0.0, 2.5, -1.0), (30.0, 30.0, 30.0))]
    scene = tr.Scene()
    scene.add_mesh(*_plane(0.0, 50.0), material=tr.Mirror(k))
    scene.add_mesh(*_plane(5.0, 50.0, normal_up=False), material=tr.Diffuse(albedo))
    scene.add_point_light(*lights[0])
    cam = tr.Camera((0.0, 1.0, 0.0), (0.0, 0.0, -0.5), (0.0, 1.0, 0.0), 40.0)
    O, D = cam.rays(W, H, SPP)
    P = O + (-O[..., 1] / D[..., 1])[..., None] * D                    # on the mirror
    R = D * [1.0, -1.0, 1.0]
    Q = (P + ((5.0 - P[..., 1]) / R[..., 1])[..., None] * R).reshape(-1, 3)   # on the ceiling
    expect = np.asarray(k) * _lambert(Q, np.tile([0.0, -1.0, 0.0], (len(Q), 1)), albedo, lights)
    expect = expect.reshape(H, W, SPP, 3).mean(axis=2)
    img = ref_mitsuba.render(scene, cam, W, H, spp=SPP, max_depth=1)
    np.testing.assert_allclose(img, expect, rtol=1e-4, atol=1e-7)
    # max_depth counts specular bounces: with none, the mirror is black.
    assert ref_mitsuba.render(scene, cam, W, H, spp=1, max_depth=0).max() == 0.0


def test_scene_dict_maps_materials_and_refuses_unknown_shapes(ref_mitsuba):
    assert ref_mitsuba.bsdf_dict(tr.Diffuse((0.1, 0.2, 0.3))) == {
        "type": "twosided", "bsdf": {"type": "diffuse",
                                     "reflectance": {"type": "rgb", "value": [0.1, 0.2, 0.3]}}}
    assert ref_mitsuba.bsdf_dict(tr.Mirror(0.9))["bsdf"] == {
        "type": "conductor", "material": "none",
        "specular_reflectance": {"type": "rgb", "value": [0.9, 0.9, 0.9]}}
    assert ref_mitsuba.bsdf_dict(tr.Glass(1.33)) == {"type": "dielectric", "int_ior": 1.33,
                                                     "ext_ior": 1.0}

    class Odd:
        kind, material = "superellipsoid", tr.Diffuse()
    fake = type("S", (), {"geometries": [Odd()], "lights": []})()
    assert ref_mitsuba.unsupported_geometries(fake) == [(0, "superellipsoid")]
    with pytest.raises(ValueError, match="superellipsoid"):
        ref_mitsuba.scene_dict(fake, tr.Camera(), 8, 6)


_FALLBACK = textwrap.dedent("""
    import sys, numpy as np
    sys.path.insert(0, {root!r})
    import tracer as tr
    from reference import mitsuba
    from tests.test_reference_mitsuba import small_scene
    scene, cam = small_scene()
    img = mitsuba.render(scene, cam, 32, 24, spp=4, max_depth=4)
    np.save({out!r}, img)
    print("VARIANT", mitsuba.variant())
""")


def small_scene():
    """Spheres of the three materials on a floor, two lights (the fallback's test scene)."""
    scene = tr.Scene()
    scene.add_mesh(*_plane(0.0, 5.0), material=tr.Diffuse((0.7, 0.7, 0.6)))
    scene.add_sphere((-1.1, 0.5, 0.0), 0.5, material=tr.Diffuse((0.8, 0.2, 0.2)))
    scene.add_sphere((0.0, 0.5, -0.3), 0.5, material=tr.Mirror(0.9))
    scene.add_sphere((1.1, 0.5, 0.2), 0.5, material=tr.Glass(1.5))
    scene.add_point_light((2.0, 4.0, 3.0), 40.0)
    scene.add_point_light((-3.0, 2.0, 2.0), (5.0, 6.0, 8.0))
    return scene, tr.Camera((0.0, 1.5, 4.0), (0.0, 0.4, 0.0), (0.0, 1.0, 0.0), 40.0)


@pytest.mark.slow
def test_fallback_to_scalar_renders_the_same_image(ref_mitsuba, tmp_path):
    # A process has one LLVM: the forced failure runs in a child, which must fall back to
    # scalar_rgb and render what this process renders (llvm_ad_rgb where available).
    out = tmp_path / "scalar.npy"
    env = dict(os.environ, REFERENCE_LLVM_PROBE="fail")
    env.pop("REFERENCE_MITSUBA_VARIANT", None)
    proc = subprocess.run([sys.executable, "-c", _FALLBACK.format(root=str(ROOT), out=str(out))],
                          env=env, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "VARIANT scalar_rgb" in proc.stdout, proc.stdout
    scalar = np.load(out)
    scene, cam = small_scene()
    here = ref_mitsuba.render(scene, cam, 32, 24, spp=4, max_depth=4)
    # The notes measured llvm vs scalar within 2.5e-4 (silhouettes: llvm intersects spheres in
    # float32, scalar in float64); here they agree to 2.3e-5. 1e-3 leaves room for one sample
    # of a silhouette pixel to flip on another CPU; the mean must stay at float32 noise.
    m = compare.images(scalar, here)
    assert m["max_abs"] <= 1e-3 and m["mean_abs"] <= 1e-5 and m["de2000_p99"] <= 0.01, m


MITSUBA_TESSELLATE = 1000   # triangles per analytic shape for scenes Mitsuba cannot hold


@pytest.mark.slow
@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_shipped_scene_agrees_with_mitsuba(ref_mitsuba, path, tmp_path):
    from tracer.sceneio import load_scene
    scene, camera, settings = load_scene(path)
    if ref_mitsuba.unsupported_geometries(scene):
        # Mitsuba has no superellipsoids, conoids or cylindroids: compare the same scene with
        # every analytic shape tessellated, the same triangles on both sides.
        scene, camera, settings = load_scene(path, tessellate=MITSUBA_TESSELLATE)
    depth = settings["max_depth"]
    ours = tr.render(scene, camera, W, H, spp=SPP, max_depth=depth, progress=False)
    ref = ref_mitsuba.render(scene, camera, W, H, spp=SPP, max_depth=depth)
    m = compare.images(ours, ref)
    mean_tol = check.TOLERANCES["de2000_mean"][0]
    p99_tol = check.TOLERANCES["de2000_p99"][0]
    if not (m["de2000_mean"] <= mean_tol and m["de2000_p99"] <= p99_tol):
        diff = compare.diff_image(ours, ref, tmp_path / f"{path.stem}_diff.png")
        np.save(tmp_path / f"{path.stem}_tracer.npy", ours)
        np.save(tmp_path / f"{path.stem}_mitsuba.npy", ref)
        pytest.fail(f"{path.name} at {W}x{H}, {SPP} spp, depth {depth}: CIEDE2000 mean "
                    f"{m['de2000_mean']:.3f} (<= {mean_tol}), p99 {m['de2000_p99']:.3f} "
                    f"(<= {p99_tol}), worst pixel (row, col) {m['worst_pixel']}, "
                    f"{m['n_over']} pixels over 1; difference image: {diff}")


def _materials_scenes():
    """Small scenes for what the shipped ones may not show: smooth (vertex-normal) and flat
    meshes, a mirror seen from its back, glass meshes and spheres, a back-lit diffuse quad."""
    try:
        from test_reference_embree import icosphere
    except ImportError:       # tests/ imported as a package
        from tests.test_reference_embree import icosphere
    V, F = icosphere(2)
    cam = tr.Camera((0.0, 0.5, 5.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 40.0)
    quad = np.array([[-2, -1, 0], [2, -1, 0], [2, 2, 0], [-2, 2, 0]], float)
    out = {}
    s = tr.Scene()
    s.add_mesh(V * 0.8 + [-1, 0, 0], F, tr.Diffuse((0.8, 0.6, 0.4)), smooth=True)
    s.add_mesh(V * 0.8 + [1, 0, 0], F, tr.Diffuse((0.4, 0.6, 0.8)))
    s.add_point_light((0, 3, 4), (40, 40, 40))
    out["smooth_and_flat"] = (s, 5)
    s = tr.Scene()
    s.add_mesh(quad, [[0, 2, 1], [0, 3, 2]], tr.Mirror((0.9, 0.8, 0.7)))    # faces away
    s.add_sphere((0, 0, 2), 0.5, tr.Diffuse((0.2, 0.8, 0.2)))
    s.add_point_light((1, 3, 4), (30, 30, 30))
    out["mirror_back"] = (s, 5)
    s = tr.Scene()
    s.add_mesh(V * 0.7 + [-0.9, 0, 0], F, tr.Glass(1.5), smooth=True)
    s.add_sphere((0.9, 0, 0), 0.7, tr.Glass(1.33))
    s.add_mesh([[-5, -1, -3], [5, -1, -3], [5, 4, -3], [-5, 4, -3]], [[0, 1, 2], [0, 2, 3]],
               tr.Diffuse((0.7, 0.3, 0.3)))
    s.add_mesh([[-5, -1, -3], [5, -1, -3], [5, -1, 5], [-5, -1, 5]], [[0, 2, 1], [0, 3, 2]],
               tr.Diffuse((0.3, 0.7, 0.3)))
    s.add_point_light((0, 3, 2), (30, 30, 30))
    s.add_point_light((-2, 1, -2), (5, 5, 5))
    out["glass"] = (s, 8)
    s = tr.Scene()
    s.add_mesh(quad, [[0, 1, 2], [0, 2, 3]], tr.Diffuse(0.8))
    s.add_point_light((0, 0, -2), (30, 30, 30))       # behind the quad: lights nothing we see
    s.add_point_light((0, 1, 3), (3, 3, 3))
    out["backlit"] = (s, 5)
    return cam, out


@pytest.mark.slow
@pytest.mark.parametrize("name", ["smooth_and_flat", "mirror_back", "glass", "backlit"])
def test_material_scenes_agree_with_mitsuba(ref_mitsuba, name, tmp_path):
    cam, scenes = _materials_scenes()
    scene, depth = scenes[name]
    ours = tr.render(scene, cam, W, H, spp=SPP, max_depth=depth, progress=False)
    ref = ref_mitsuba.render(scene, cam, W, H, spp=SPP, max_depth=depth)
    m = compare.images(ours, ref)
    if not (m["de2000_mean"] <= check.TOLERANCES["de2000_mean"][0]
            and m["de2000_p99"] <= check.TOLERANCES["de2000_p99"][0]):
        diff = compare.diff_image(ours, ref, tmp_path / f"{name}_diff.png")
        pytest.fail(f"{name}: {m}; difference image: {diff}")


def test_there_are_shipped_scenes():
    assert SCENES, "experiments/scenes/*.toml: no scene to validate"


# ---- tracer check ---------------------------------------------------------------------------
@pytest.mark.slow
def test_tracer_check_passes_a_shipped_scene_and_writes_images(ref_mitsuba, tmp_path, capsys):
    path = CHECK_SCENE
    status = cli.main(["check", str(path), "--size", "32x24", "--spp", "4", "--rays", "512",
                         "--precision", "float64", "float32", "-o", str(tmp_path)])
    out = capsys.readouterr().out
    assert status == 0, out
    assert "all tolerances hold" in out and "tolerances:" in out and "dE00 mean" in out
    assert ref_mitsuba.variant() in out
    for accel in tr.accelerators():
        assert (tmp_path / f"{path.stem}_diff_{accel}_float32.png").exists()
    assert (tmp_path / f"{path.stem}_mitsuba.png").exists()


@pytest.mark.slow
def test_tracer_check_tessellates_shapes_mitsuba_lacks(ref_mitsuba, tmp_path, capsys):
    path = ROOT / "experiments" / "scenes" / "paper_scene.toml"
    status = cli.main(["check", str(path), "--size", "32x24", "--spp", "1", "--rays", "64",
                       "--accel", "bvh", "--tessellate", "200", "-o", str(tmp_path)])
    out = capsys.readouterr().out
    assert status == 0 and "dE00 mean" in out, out


@pytest.mark.slow
def test_tracer_check_fails_on_a_wrong_image(ref_mitsuba, tmp_path, capsys, monkeypatch):
    real = tr.render
    monkeypatch.setattr(tr, "render", lambda *a, **k: real(*a, **k) * np.float32(1.1))
    status = cli.main(["check", str(CHECK_SCENE), "--size", "32x24", "--rays", "64",
                       "--accel", "brute", "-o", str(tmp_path)])
    out = capsys.readouterr().out
    assert status == 1 and "FAILED" in out and "de2000_mean" in out and "_diff_" in out, out


def test_tracer_check_usage_errors(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[[spheres]]\nradius = -1\n")
    assert cli.main(["check", str(bad), "-o", str(tmp_path)]) == cli.EXIT_USAGE
    assert "radius" in capsys.readouterr().err
    assert cli.main(["check", str(CHECK_SCENE), "--accel", "nope", "-o", str(tmp_path)]) == \
        cli.EXIT_USAGE
    assert "valid:" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["check", str(CHECK_SCENE), "--spp", "3"])   # not a square

"""Issue 11, Python-side validation: scale-safe normalisation (camera, rotation axes), copies of
the caller's arrays, limits (tessellate, image size, spp), clear errors for bad values, adding
geometry during queries, and framing (tr.Camera.framing, [camera] frame, the automatic light,
tracer info, tracer --version)."""
import math
import os
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import tracer as tr
from tracer.camera import MAX_PIXELS, MAX_SPP, bounding_sphere, image_size
from tracer.sceneio import SceneFileError, load_scene
from tracer.shapes import MAX_TRIANGLES
from tracer.validate import int_in_range, real_array, unit, unit_rows

ROOT = Path(__file__).resolve().parents[1]
TRIANGLE_V = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]


def write(tmp_path, text, name="scene.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def subprocess_env():
    path = os.pathsep.join(p for p in [str(ROOT), os.environ.get("PYTHONPATH")] if p)
    return dict(os.environ, PYTHONPATH=path)


def cli(*args, timeout=120):
    """`tracer ARGS` in a subprocess with a time limit: (status, stdout, stderr)."""
    p = subprocess.run([sys.executable, "-m", "tracer.cli", *map(str, args)], capture_output=True,
                       text=True, timeout=timeout, env=subprocess_env())
    return p.returncode, p.stdout, p.stderr


# ---- the helpers ----------------------------------------------------------------------------
@pytest.mark.parametrize("v", [(0, 1e155, 0), (0, 1e308, 0), (0, 1e-320, 0), (0, 5e-324, 0),
                               (1e-320, 1e-320, 0), (1e308, 1e308, 0)])
def test_unit_scales_before_normalising(v):
    u = unit(v, "v")
    assert np.all(np.isfinite(u))
    np.testing.assert_allclose(u, np.asarray(v) / max(np.abs(v)) / np.linalg.norm(
        np.asarray(v) / max(np.abs(v))), rtol=1e-15)
    assert abs(np.linalg.norm(u) - 1.0) < 1e-15


@pytest.mark.parametrize("v, message", [((0, 0, 0), "must not be the zero vector"),
                                        ((0, np.nan, 0), "must be finite"),
                                        ((0, np.inf, 0), "must be finite"),
                                        ((0, 1), "must be 3 numbers"),
                                        ((1j, 0, 0), "complex"),
                                        ((True, 0, 0), "booleans")])
def test_unit_rejects_what_has_no_direction(v, message):
    with pytest.raises(ValueError, match=message):
        unit(v, "axis")


def test_int_in_range():
    assert int_in_range("n", 3, 1, 5) == 3 and int_in_range("n", 4.0, 1) == 4
    assert int_in_range("n", np.int64(2), 1, 5) == 2
    for bad in (True, np.bool_(True), 2.5, math.inf, math.nan, "3", None, 1 + 0j):
        with pytest.raises(ValueError, match="n must be an integer, got"):
            int_in_range("n", bad, 1, 5)
    with pytest.raises(ValueError, match=r"n must be an integer in \[1, 5\], got 2147483648"):
        int_in_range("n", 2 ** 31, 1, 5)


def test_real_array_copies_and_rejects_bool_and_complex():
    a = np.arange(6.0).reshape(2, 3)
    b = real_array(a, "a")
    assert not np.shares_memory(a, b)
    assert real_array(a, "a", copy=False) is a
    for bad, what in ((np.ones(3, bool), "booleans"), (np.ones(3, complex), "complex"),
                      (np.array(["x"]), "dtype"), ([[1, 2], [3]], "array of numbers")):
        with pytest.raises(ValueError, match=what):
            real_array(bad, "a")


# ---- 1 and 9: norms that overflow or underflow ---------------------------------------------
@pytest.mark.parametrize("kw", [dict(origin=(0, 0, 1e155)), dict(origin=(0, 0, 1e300)),
                                dict(up=(0, 1e155, 0)), dict(up=(0, 1e-320, 0)),
                                dict(origin=(0, 0, 1e-320), target=(0, 0, 0))])
def test_camera_frame_of_huge_and_tiny_vectors(kw):
    f, r, u = tr.Camera(**kw).frame()
    np.testing.assert_allclose(np.array([f, r, u]), [[0, 0, -1], [1, 0, 0], [0, 1, 0]],
                               atol=1e-15)


@pytest.mark.parametrize("kw, message", [
    (dict(up=(0, 0, 0)), "up must not be the zero vector"),
    (dict(up=(0, np.nan, 0)), "up must be 3 finite numbers"),
    (dict(up=(0, 0, 1e155)), "parallel"),
    (dict(origin=(0, 0, 1e308), target=(0, 0, -1e308)), "target - origin overflows"),
    (dict(origin=(1j, 0, 0)), "complex"),
    (dict(fov=True), "fov"),
])
def test_camera_rejects_degenerate_vectors(kw, message):
    with pytest.raises(ValueError, match=message):
        tr.Camera(**kw)


def test_huge_camera_up_renders_as_the_unit_one():
    scene = tr.Scene()
    scene.add_sphere((0.3, 0.2, 0), 1.0)
    scene.add_point_light((2, 3, 4), 30)
    a = tr.render(scene, tr.Camera(up=(0, 1e155, 0)), 16, 12)
    b = tr.render(scene, tr.Camera(up=(0, 1e-320, 0)), 16, 12)
    c = tr.render(scene, tr.Camera(), 16, 12)
    assert c.max() > 0.1
    np.testing.assert_array_equal(a, c)
    np.testing.assert_array_equal(b, c)


def test_far_camera_renders_in_a_subprocess():
    """Camera(origin=(0,0,1e155)) used to give a NaN frame (and a SIGSEGV in the BVH)."""
    code = textwrap.dedent("""
        import tracer as tr
        s = tr.Scene(); s.add_sphere(); s.add_point_light((2, 2, 2), 10)
        for accel in tr.accelerators():
            image = tr.render(s, tr.Camera(origin=(0, 0, 1e155)), 16, 16, accel=accel)
            assert image.max() == 0.0      # a unit sphere 1e155 away covers no pixel
        print("ok")
        """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env=subprocess_env())
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr


@pytest.mark.parametrize("scale", [1e160, 1e300, 1e-170, 1e-300])
def test_vertex_normals_of_huge_and_tiny_meshes(scale):
    """smooth=True meshes: the area-weighted normals used to overflow (|cross| above 1e308) or
    underflow to zero."""
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    F = [[0, 1, 2], [0, 3, 1]]
    s = tr.Scene()
    ref = s.add_mesh(V, F, smooth=True)
    g = s.add_mesh(V * scale, F, smooth=True)
    np.testing.assert_allclose(s.geometries[g].normals, s.geometries[ref].normals, atol=1e-15)
    np.testing.assert_allclose(s.geometries[ref].normals[0], [0, 0.5 ** 0.5, 0.5 ** 0.5])
    assert unit_rows(np.array([[0, 0, 0], [np.inf, 0, 0], [0, 3e-320, 0]])).tolist() == [
        [0, 0, 0], [0, 0, 0], [0, 1, 0]]


@pytest.mark.parametrize("scale", [1e200, 1e-320, 1e-300, 1e300])
def test_rotation_axis_of_any_length(scale):
    """rotation=((0,0,1e200), 90) used not to rotate; 1e-320 said "vertices must be finite"."""
    s = tr.Scene()
    ref = s.add_superellipsoid(radii=(1, 2, 3), rotation=((0, 0, 1), 90))
    g = s.add_superellipsoid(radii=(1, 2, 3), rotation=((0, 0, scale), 90))
    np.testing.assert_array_equal(s.geometries[g].params, s.geometries[ref].params)
    t = s.add_conoid(rotation=((0, 0, scale), 90), tessellate=50)
    t0 = s.add_conoid(rotation=((0, 0, 1), 90), tessellate=50)
    np.testing.assert_allclose(s.mesh(t)[0], s.mesh(t0)[0], atol=1e-15)


def test_rotation_axis_zero_is_an_error():
    with pytest.raises(ValueError, match="rotation axis must not be the zero vector"):
        tr.Scene().add_superellipsoid(rotation=((0, 0, 0), 90))


@pytest.mark.parametrize("axis", ["[1e308, 1e308, 0]", "[1e-320, 1e-320, 0]", "[1, 1, 0]"])
def test_toml_rotate_axis_of_any_length(tmp_path, axis):
    scene, _, _ = load_scene(write(tmp_path, f"""
        [[meshes]]
        vertices = {TRIANGLE_V}
        faces = [[0, 1, 2]]
        rotate = {{axis = {axis}, degrees = 180}}
        [[planes]]
        normal = [0, 1e-320, 0]
        """))
    V, _ = scene.mesh(0)
    np.testing.assert_allclose(V, [[0, 0, 0], [0, 1, 0], [1, 0, 0]], atol=1e-15)
    P, _ = scene.mesh(1)
    np.testing.assert_allclose(P[:, 1], 0.0)


def test_toml_rotate_axis_zero_is_an_error(tmp_path):
    path = write(tmp_path, f"""
        [[meshes]]
        vertices = {TRIANGLE_V}
        faces = [[0, 1, 2]]
        rotate = {{axis = [0, 0, 0], degrees = 90}}
        """)
    with pytest.raises(SceneFileError, match=r"meshes\[0\].rotate.axis: expected"):
        load_scene(path)


# ---- 4: tessellate has a maximum -------------------------------------------------------------
@pytest.mark.parametrize("add", ["add_sphere", "add_superellipsoid", "add_conoid",
                                 "add_cylindroid"])
@pytest.mark.parametrize("n", [MAX_TRIANGLES + 1, 10 ** 16, 9223372036854775807, 2 ** 70])
def test_tessellate_above_the_maximum_is_an_error(add, n):
    with pytest.raises(ValueError, match=rf"tessellate must be a triangle count in \[1, "
                                         rf"{MAX_TRIANGLES}\], got {n}"):
        getattr(tr.Scene(), add)(tessellate=n)


def test_tessellate_maximum_in_scene_files(tmp_path):
    path = write(tmp_path, "[[spheres]]\ntessellate = 9223372036854775807\n")
    with pytest.raises(SceneFileError, match=r"spheres\[0\]: tessellate must be a triangle count"):
        load_scene(path)
    with pytest.raises(ValueError, match="tessellate must be an integer in"):
        load_scene(write(tmp_path, "[[spheres]]\n", "b.toml"), tessellate=10 ** 16)


def test_cli_tessellate_maximum(tmp_path):
    path = write(tmp_path, "[[spheres]]\n")
    status, _, err = cli("render", path, "--tessellate", "10000000000000000", "-o",
                         tmp_path / "x.png", timeout=60)
    assert status == 2 and "--tessellate: expected an integer in [1, 10000000]" in err
    assert "Traceback" not in err


# ---- 6: add_* copies the caller's arrays ---------------------------------------------------
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_add_mesh_copies_the_callers_arrays(dtype, precision):
    V = np.array(TRIANGLE_V, dtype=dtype)
    F = np.array([[0, 1, 2]], dtype=np.int32)
    N = np.tile(np.array([0, 0, 1], dtype=dtype), (3, 1))
    s = tr.Scene()
    s.add_mesh(V, F, smooth=True, normals=N)
    O, D = [[0.2, 0.2, 1.0]], [[0.0, 0.0, -1.0]]
    before = s.intersect(O, D, precision=precision)            # builds and caches the BVH
    V += 5.0                                                    # move it away ...
    V[0, 0] = np.nan                                            # ... and break it
    F[0] = [2, 2, 2]
    N[:] = np.nan
    for accel in ("bvh", "brute"):                              # cached, and built afresh
        after = s.intersect(O, D, precision=precision, accel=accel)
        assert after.geom_id[0] == 0 and after.t[0] == before.t[0] == 1.0
    np.testing.assert_array_equal(s.mesh(0)[0], TRIANGLE_V)
    np.testing.assert_array_equal(s.mesh(0)[1], [[0, 1, 2]])
    assert np.all(np.isfinite(s.geometries[0].normals))


def test_add_point_light_copies_the_position():
    p = np.array([1.0, 2.0, 3.0])
    s = tr.Scene()
    s.add_point_light(p, 5.0)
    p[:] = np.nan
    np.testing.assert_array_equal(s.lights[0][0], [1.0, 2.0, 3.0])


# ---- 11: clear errors for bad values ---------------------------------------------------------
@pytest.mark.parametrize("vertices, faces, message", [
    (np.array(TRIANGLE_V, complex), [[0, 1, 2]], "vertices must hold real numbers.*complex"),
    (np.ones((3, 3), bool), [[0, 1, 2]], "vertices must hold real numbers.*booleans"),
    (TRIANGLE_V, np.array([[0, 1, 2]], complex), "faces must be integer vertex indices"),
    (TRIANGLE_V, np.array([[0, 1, 1]], bool), "faces must be integer vertex indices"),
    (TRIANGLE_V, np.array([[0, 1, 2 ** 64 - 1]], np.uint64),
     r"got min 0 max 18446744073709551615"),
    (TRIANGLE_V, [[0, 1, 2.5]], "non-integral"),
    (TRIANGLE_V, [[0, 1, np.nan]], "non-integral"),
    (TRIANGLE_V, [[0, 1, -1.0]], r"got min -1 max 1"),
])
def test_add_mesh_rejects_bad_arrays(vertices, faces, message):
    with pytest.raises(ValueError, match=message):
        tr.Scene().add_mesh(vertices, faces)


def test_mesh_normals_and_rays_must_be_real():
    s = tr.Scene()
    with pytest.raises(ValueError, match="normals must hold real numbers"):
        s.add_mesh(TRIANGLE_V, [[0, 1, 2]], smooth=True, normals=np.ones((3, 3), complex))
    s.add_mesh(TRIANGLE_V, [[0, 1, 2]])
    with pytest.raises(ValueError, match="origins must hold real numbers"):
        s.intersect(np.ones((1, 3), bool), [[0, 0, -1]])
    with pytest.raises(ValueError, match="tfar must hold real numbers"):
        s.intersect([[0, 0, 1]], [[0, 0, -1]], tfar=1j)


@pytest.mark.parametrize("make, message", [
    (lambda: tr.Scene().add_sphere(radius=True), "radius must be a real number, got True"),
    (lambda: tr.Scene().add_sphere(radius=1j), "radius must be a real number, got 1j"),
    (lambda: tr.Scene().add_superellipsoid(e1=True), "e1 must be a positive number, got True"),
    (lambda: tr.Scene().add_conoid(width=True), "width must be a positive number, got True"),
    (lambda: tr.Scene().add_sphere(smooth="no"), "smooth must be True or False, got 'no'"),
    (lambda: tr.Scene().add_superellipsoid(tessellate=50, smooth=1), "smooth must be True or False, got 1"),
    (lambda: tr.Scene().add_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], smooth=None),
     "smooth must be True or False, got None"),
    (lambda: tr.Scene().add_superellipsoid(rotation=((0, 0, 1), True)), "rotation angle"),
    (lambda: tr.Diffuse(True), "Diffuse albedo must hold real numbers.*booleans"),
    (lambda: tr.Diffuse((1j, 0, 0)), "Diffuse albedo must hold real numbers.*complex"),
    (lambda: tr.Mirror(np.ones(3, bool)), "Mirror reflectance must hold real numbers"),
    (lambda: tr.Glass(True), "Glass ior must be a real number, got True"),
    (lambda: tr.Scene().add_point_light(np.ones(3, bool)), "position must hold real numbers"),
    (lambda: tr.Scene().add_point_light((0, 0, 0), True), "intensity must hold real numbers"),
])
def test_scalars_and_colours_must_be_real(make, message):
    with pytest.raises(ValueError, match=message):
        make()


@pytest.mark.parametrize("kw, message", [
    (dict(width=True), "width must be an integer, got True"),
    (dict(height=2.5), "height must be an integer, got 2.5"),
    (dict(width=100000, height=100000), "image size 100000x100000 has 10000000000 pixels"),
    (dict(spp=46340 ** 2), rf"spp must be an integer in \[1, {MAX_SPP}\], got 2147395600"),
    (dict(spp=4611686014132420609), "spp must be an integer in"),
    (dict(width=8192, height=8192, spp=MAX_SPP), r"camera samples; at most 1099511627776"),
    (dict(min_weight=True), "min_weight must be a real number, got True"),
    (dict(min_weight="0.1"), "min_weight must be a real number, got '0.1'"),
    (dict(min_weight=-0.5), "min_weight must be a finite number >= 0, got -0.5"),
])
def test_render_checks_sizes_before_allocating(kw, message):
    s = tr.Scene()
    s.add_sphere()
    args = {"width": 4, "height": 4, **kw}
    with pytest.raises(ValueError, match=message):
        tr.render(s, tr.Camera(), args.pop("width"), args.pop("height"), **args)


def test_core_render_rejects_a_non_square_spp_near_int_max():
    """binding.c's square-root loop used an int (k + 1)^2, which overflows for spp near 2^31;
    tr.render stops such spp first, so this calls the core directly, in a subprocess."""
    code = textwrap.dedent("""
        import numpy as np, tracer as tr
        from tracer import _core
        from tracer.render import _scene_tables
        s = tr.Scene(); s.add_sphere()
        core, cap = s._prepared("bvh", 64, {})
        mats, lights = _scene_tables(s)
        f, r, u = tr.Camera().frame()
        cam = np.concatenate([(0, 0, 5), f, r, u, [0.3]])
        image = np.zeros((1, 1, 3), np.float32)
        try:
            _core.render(core, cap, cam, mats, lights, 1, 1, 2 ** 31 - 1, 1, 0.0, 0, 1, 1, image)
        except ValueError as exc:
            print(exc)
        """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       env=subprocess_env())
    assert p.returncode == 0 and p.stdout.strip() == "spp must be a square", p.stderr


def test_image_size_limits():
    assert image_size(8192, 8192) == (8192, 8192)
    assert image_size(MAX_PIXELS, 1) == (MAX_PIXELS, 1)
    with pytest.raises(ValueError, match="pixels; at most"):
        image_size(8193, 8192)


@pytest.mark.parametrize("args, message", [
    (["--spp", "4611686014132420609"], "--spp: expected an integer in [1, 1048576]"),
    (["--spp", "2147395600"], "--spp: expected an integer in [1, 1048576]"),
    (["--size", "100000x100000"], "--size: image size 100000x100000 has 10000000000 pixels"),
    (["--size", "0x5"], "--size: width and height must be positive"),
])
def test_cli_bad_numbers_are_usage_errors(tmp_path, args, message):
    path = write(tmp_path, "[[spheres]]\n")
    status, _, err = cli("render", path, "-o", tmp_path / "x.png", *args, timeout=60)
    assert status == 2, err
    assert message in err and "Traceback" not in err


@pytest.mark.parametrize("text, key, message", [
    ("[render]\nspp = 4611686014132420609\n", "render.spp", "a square number of samples"),
    ("[render]\nwidth = 100000000000\n", "render.width", "a positive integer of at most"),
    ("[render]\nwidth = 100000\nheight = 100000\n", "render", "pixels; at most"),
    ("[render]\nwidth = true\n", "render.width", "got true (boolean)"),
])
def test_scene_file_sizes_are_bounded(tmp_path, text, key, message):
    with pytest.raises(SceneFileError) as info:
        load_scene(write(tmp_path, text))
    assert info.value.key == key and message in str(info.value)


def test_adding_geometry_during_queries_from_another_thread():
    """add_* from another thread used to pair a query with an accelerator of another scene
    state ("accelerator was built for another scene or precision"; within a second here)."""
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1.0)
    O = np.tile([0.0, 0.0, 5.0], (200, 1))
    D = np.tile([0.0, 0.0, -1.0], (200, 1))
    errors, stop, queries = [], threading.Event(), [0]

    def query():
        try:
            while not stop.is_set():
                hits = s.intersect(O, D, threads=1)
                assert np.all(hits.geom_id == 0)           # the first sphere is always there
                assert np.all(s.occluded(O, D, threads=1))
                if queries[0] % 50 == 0:
                    tr.render(s, tr.Camera(), 4, 4, threads=1)
                queries[0] += 1
        except Exception as exc:                            # pragma: no cover - the bug
            errors.append(exc)

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)                             # switch threads often
    workers = [threading.Thread(target=query) for _ in range(2)]
    try:
        for w in workers:
            w.start()
        t0, k = time.perf_counter(), 0
        while time.perf_counter() - t0 < 1.5 and not errors:
            s.add_sphere((3.0 + k % 50, 0, 0), 0.5)
            s.add_point_light((0, 5, 5), 1.0)
            k += 1
    finally:
        stop.set()
        for w in workers:
            w.join(timeout=60)
        sys.setswitchinterval(interval)
    assert not errors, errors[0]
    assert queries[0] > 10 and len(s.geometries) == k + 1


def test_a_scene_with_its_lock_pickles_and_copies():
    import copy
    import pickle
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1.0)
    s.intersect([[0, 0, 5]], [[0, 0, -1]])                  # C structures cached
    for t in (pickle.loads(pickle.dumps(s)), copy.copy(s)):
        assert t._lock is not s._lock and not t._cores and not t._accels
        assert t.intersect([[0, 0, 5]], [[0, 0, -1]]).t[0] == 4.0
        t.add_sphere((3, 0, 0), 0.5)                        # the copy's own lock works
        assert len(t.geometries) == 2 and len(s.geometries) == 1


# ---- 13: framing -------------------------------------------------------------------------------
def _corners(scene):
    lo, hi = scene.bounds()
    return np.array([[(lo, hi)[(k >> a) & 1][a] for a in range(3)] for k in range(8)])


def _project(camera, P, aspect):
    """Normalised image coordinates in [-1, 1] of points P, and their depths."""
    f, r, u = camera.frame()
    d = P - np.asarray(camera.origin)
    z = d @ f
    th = math.tan(math.radians(camera.fov) / 2)
    return (d @ r) / (z * th * aspect), (d @ u) / (z * th), z


@pytest.mark.parametrize("aspect", [0.25, 1.0, 4 / 3, 3.0])
@pytest.mark.parametrize("direction", [(0, 0, -1), (1, -2, 0.5), (-3, 0, 0)])
def test_framing_fits_the_bounding_sphere(aspect, direction):
    s = tr.Scene()
    s.add_sphere((10, 0, 0), 2.0)
    s.add_mesh([[0, 0, 0], [1, 0, 0], [0, 30, 0]], [[0, 1, 2]])
    up = (0, 0, 1) if direction == (-3, 0, 0) else (0, 1, 0)
    cam = tr.Camera.framing(s, direction=direction, fov=30, up=up, aspect=aspect)
    center, radius = bounding_sphere(s)
    np.testing.assert_allclose(cam.target, center)
    f, _, _ = cam.frame()
    np.testing.assert_allclose(f, unit(direction, "d"), atol=1e-15)
    x, y, z = _project(cam, _corners(s), aspect)
    assert np.all(z > 0) and np.all(np.abs(x) <= 1) and np.all(np.abs(y) <= 1)
    # the sphere is tangent to the narrower of the two fields of view
    distance = np.linalg.norm(np.subtract(cam.origin, center))
    half = min(math.radians(15), math.atan(math.tan(math.radians(15)) * aspect))
    assert distance * math.sin(half) == pytest.approx(radius, rel=1e-12)


def test_framing_shows_the_object_large():
    """The point of framing: a small model far from the origin fills the image."""
    s = tr.Scene()
    s.add_sphere((1000, 50, -20), 0.01)
    cam = tr.Camera.framing(s, fov=40, aspect=1.0)
    O, D = cam.rays(64, 64)
    covered = np.mean(s.intersect(O.reshape(-1, 3), D.reshape(-1, 3)).geom_id >= 0)
    # The bounding sphere of the sphere's box (radius sqrt(3) r) touches the square image's
    # edges, so the sphere's disc covers about pi/4 / 3 of it.
    assert covered == pytest.approx(math.pi / 12, rel=0.1)


@pytest.mark.parametrize("kw, message", [
    (dict(), "cannot frame an empty scene"),
    (dict(direction=(0, 0, 0)), "direction must not be the zero vector"),
    (dict(aspect=0), "aspect must be a positive number"),
    (dict(fov=180), "fov"),
])
def test_framing_errors(kw, message):
    s = tr.Scene()
    if "direction" in kw or "aspect" in kw or "fov" in kw:
        s.add_sphere()
    with pytest.raises(ValueError, match=message):
        tr.Camera.framing(s, **kw)


def test_framing_what_float64_cannot_place_is_an_error():
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1e308)
    with pytest.raises(ValueError, match="cannot frame the scene: a camera .* not representable"):
        tr.Camera.framing(s)


def test_framing_a_point_is_an_error():
    s = tr.Scene()
    s.add_mesh([[1, 2, 3]] * 3, [[0, 1, 2]])
    with pytest.raises(ValueError, match="zero size"):
        tr.Camera.framing(s)


def test_scene_file_frame_and_automatic_light(tmp_path):
    text = """
        [render]
        width = 40
        height = 20
        [camera]
        origin = [0, 0, 0]
        target = [0, 0, -1]
        frame = true
        [[spheres]]
        center = [500, 7, 3]
        radius = 0.5
        """
    scene, camera, settings = load_scene(write(tmp_path, text))
    expect = tr.Camera.framing(scene, direction=(0, 0, -1), fov=40, aspect=2.0)
    assert camera == expect
    ((position, intensity),) = scene.lights
    center, radius = bounding_sphere(scene)
    f, r, u = camera.frame()
    np.testing.assert_allclose(position, center + 2 * radius * (u + r - f) / math.sqrt(3))
    np.testing.assert_allclose(intensity, math.pi * (2 * radius) ** 2)
    image = tr.render(scene, camera, 40, 20)
    assert image.max() > 0.3
    # size= (tracer render --size) is what framing fits
    _, camera2, settings2 = load_scene(write(tmp_path, text), size=(20, 40))
    assert (settings2["width"], settings2["height"]) == (20, 40)
    assert camera2 == tr.Camera.framing(scene, direction=(0, 0, -1), fov=40, aspect=0.5)
    # frame=False overrides the file; without framing a file without lights has none
    scene3, camera3, _ = load_scene(write(tmp_path, text), frame=False)
    assert camera3 == tr.Camera(origin=(0, 0, 0), target=(0, 0, -1)) and scene3.lights == []


def test_scene_file_lights_auto(tmp_path):
    scene, camera, _ = load_scene(write(tmp_path, """
        [[lights]]
        auto = true
        intensity = 2
        [[lights]]
        position = [0, 9, 0]
        [[spheres]]
        radius = 2
        """))
    (p0, i0), (p1, i1) = scene.lights
    np.testing.assert_allclose(p0, 4 * math.sqrt(3) * unit((1, 1, 1), "d"))   # R = 2 sqrt(3)
    np.testing.assert_allclose(i0, 2 * math.pi * (4 * math.sqrt(3)) ** 2)
    np.testing.assert_array_equal(p1, [0, 9, 0])
    assert camera == tr.Camera()


@pytest.mark.parametrize("text, key, message", [
    ("[[lights]]\nauto = true\nposition = [0, 1, 0]\n[[spheres]]\n", "lights[0].position",
     "either position or auto = true"),
    ("[[lights]]\nintensity = 2\n", "lights[0].position", "missing required key"),
    ("[[lights]]\nauto = true\n", "lights[0]", "needs geometry"),
    ("[camera]\nframe = true\n", "camera.frame", "cannot frame an empty scene"),
    ("[camera]\nframe = 1\n", "camera.frame", "expected true or false"),
])
def test_scene_file_frame_and_light_errors(tmp_path, text, key, message):
    with pytest.raises(SceneFileError) as info:
        load_scene(write(tmp_path, text))
    assert info.value.key == key and message in str(info.value)


def test_cli_frame_renders_a_lit_small_model(tmp_path):
    path = write(tmp_path, """
        [render]
        width = 32
        height = 24
        [[meshes]]
        vertices = [[0, 0, 0], [0.001, 0, 0], [0, 0.001, 0]]
        faces = [[0, 1, 2]]
        translate = [40, 40, 40]
        """)
    out = tmp_path / "x.npy"
    status, _, err = cli("render", path, "--frame", "-o", out)
    assert status == 0, err
    image = np.load(out)
    assert image.shape == (24, 32, 3) and np.mean(image.sum(axis=2) > 0) > 0.1
    status, _, err = cli("render", path, "-o", out)          # without --frame: nothing seen
    assert status == 0 and np.load(out).max() == 0.0


def test_cli_info(tmp_path):
    path = write(tmp_path, """
        [[spheres]]
        [[spheres]]
        center = [3, 0, 0]
        [[meshes]]
        vertices = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
        faces = [[0, 1, 2], [0, 2, 3]]
        [[lights]]
        position = [0, 5, 0]
        """)
    status, out, err = cli("info", path)
    assert status == 0, err
    assert "geometries: 2 spheres, 1 mesh (2 triangles)" in out
    assert "lights: 1" in out
    assert "bounds: [-1, -1, -1] to [4, 1, 1] (extent [5, 2, 2])" in out
    assert "geometry memory: " in out and "bvh float64: " in out and " nodes" in out
    status, out, err = cli("info", path, "--accel", "grid", "--precision", "float32")
    assert status == 0 and "grid float32: " in out
    status, _, err = cli("info", tmp_path / "missing.toml")
    assert status == 2 and "no such scene file" in err and "Traceback" not in err


def test_cli_version():
    status, out, _ = cli("--version")
    assert status == 0 and out.strip() == f"tracer {tr.__version__}"


# ---- hypothesis: camera, rotation and scale extremes ------------------------------------------
hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, settings, strategies as st  # noqa: E402

SETTINGS = dict(deadline=None, derandomize=True, database=None, max_examples=60)
EXPONENTS = st.integers(-320, 307)
DIRECTIONS = st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 3).filter(
    lambda v: max(map(abs, v)) > 1e-3)


@settings(**SETTINGS)
@given(direction=DIRECTIONS, e=EXPONENTS)
def test_property_unit_is_scale_invariant(direction, e):
    v = np.asarray(direction)
    scaled = v * 10.0 ** e
    if not np.any(scaled):
        return                                   # scaled below the smallest subnormal
    u = unit(scaled, "v")
    assert abs(np.linalg.norm(u) - 1) < 1e-15
    # subnormals keep fewer bits: compare to what the scaled vector still holds
    tol = 1e-15 if abs(e) < 300 else 1e-2
    np.testing.assert_allclose(u, unit(v, "v"), atol=tol)


@settings(**SETTINGS)
@given(up=DIRECTIONS, e_up=EXPONENTS, e_origin=st.integers(-300, 300))
def test_property_camera_frame_is_orthonormal_at_any_scale(up, e_up, e_origin):
    origin = np.array([0.3, -0.2, 1.0]) * 10.0 ** e_origin
    up_vec = np.asarray(up) * 10.0 ** e_up
    try:
        cam = tr.Camera(origin=origin, target=(0, 0, 0), up=up_vec)
    except ValueError as exc:                    # parallel or zero: said so, nothing else
        assert "parallel" in str(exc) or "zero vector" in str(exc)
        return
    F = np.array(cam.frame())
    assert np.all(np.isfinite(F))
    np.testing.assert_allclose(F @ F.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(F[0], -unit(origin, "o"), atol=1e-15)


@settings(**SETTINGS)
@given(axis=DIRECTIONS, e=st.integers(-300, 300), degrees=st.floats(-720, 720))
def test_property_rotation_axis_length_does_not_matter(axis, e, degrees):
    from tracer.shapes import axis_angle_matrix
    R = axis_angle_matrix(np.asarray(axis) * 10.0 ** e, degrees)
    np.testing.assert_allclose(R, axis_angle_matrix(axis, degrees), atol=1e-14)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)


@settings(**SETTINGS)
@given(e=st.integers(-150, 150), offset=st.integers(-150, 150), aspect=st.floats(0.2, 5))
def test_property_framing_at_any_scale(e, offset, aspect):
    s = tr.Scene()
    s.add_sphere(np.array([1.0, -2.0, 0.5]) * 10.0 ** offset, 10.0 ** e)
    cam = tr.Camera.framing(s, direction=(1, -1, -1), fov=50, aspect=aspect)
    x, y, z = _project(cam, _corners(s), aspect)
    assert np.all(z > 0)
    assert np.all(np.abs(x) <= 1 + 1e-9) and np.all(np.abs(y) <= 1 + 1e-9)

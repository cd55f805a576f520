"""The renderer never crashes or hangs (issue 11, items 1, 2, 3 and 12): rays the renderer makes
itself that are NaN or infinite, deep specular recursion, Ctrl-C during a render or a query,
and absurd thread counts. Crash-prone cases run in a child process with a time limit."""
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import tracer as tr
from tracer.render import MAX_DEPTH



def run_child(code, timeout=120):
    """Runs `code` in a fresh interpreter (the tests' own tracer: the child's current directory
    comes first on sys.path, as under tools/sanitize.sh); returns the CompletedProcess."""
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, timeout=timeout)


def assert_ok(r):
    assert r.returncode == 0 and "ok" in r.stdout, f"rc={r.returncode}\n{r.stderr[-3000:]}"


# ---- item 1: rays with NaN or infinite components -------------------------------------------
def test_camera_far_away_renders_for_every_accelerator():
    # np.linalg.norm overflows above about 1.3e154: the camera frame may be NaN, and every
    # primary ray with it. Such rays must be misses, not a walk over garbage.
    assert_ok(run_child("""
        import numpy as np, tracer as tr
        s = tr.Scene()
        s.add_sphere((0, 0, 0), 1.0)
        s.add_mesh([[-2, -2, -1], [2, -2, -1], [0, 2, -1]], [[0, 1, 2]], material=tr.Mirror(1.0))
        s.add_point_light((2, 2, 2), 5.0)
        for acc in tr.accelerators():
            for p in ("float32", "float64"):
                img = tr.render(s, tr.Camera(origin=(0, 0, 1e155)), 16, 16, accel=acc, precision=p)
                assert img.shape == (16, 16, 3) and np.all(np.isfinite(img)), (acc, p)
        print("ok")
    """))


def test_camera_far_away_in_a_scene_file_does_not_crash_the_cli(tmp_path):
    scene = tmp_path / "far.toml"
    scene.write_text("[render]\nwidth = 8\nheight = 8\n[camera]\norigin = [0, 0, 1e155]\n"
                     "[[spheres]]\n[[lights]]\nposition = [2, 2, 2]\n")
    r = subprocess.run([sys.executable, "-m", "tracer.cli", "render", str(scene), "-o",
                        str(tmp_path / "far.npy")], capture_output=True, text=True, timeout=120)
    # An image (the camera frame computed or not), or a clean error; never a signal.
    assert r.returncode in (0, 2) and "Traceback" not in r.stderr, f"rc={r.returncode}\n{r.stderr}"


def test_nan_secondary_rays_from_overflowing_float32_normals():
    # Vertex normals of 1e39 are finite in float64 but inf in float32: the interpolated shading
    # normal, and the mirror ray made from it, are NaN. The renderer must treat such rays as
    # misses for every accelerator (before the fix the BVH walked empty lanes with them and
    # overflowed its stack: SIGSEGV).
    assert_ok(run_child("""
        import numpy as np, tracer as tr
        V = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
        F = np.array([[0, 1, 2], [0, 2, 3]])
        for acc in tr.accelerators():
            for p in ("float32", "float64"):
                s = tr.Scene()
                s.add_mesh(V, F, material=tr.Mirror(1.0), smooth=True, normals=np.full((4, 3), 1e39))
                s.add_sphere((0, 1.5, 1), 0.5)
                s.add_point_light((0, 2, 2), 5.0)
                st = {}
                img = tr.render(s, tr.Camera(origin=(0, 0.1, 5)), 16, 16, accel=acc, precision=p,
                                stats=st)
                assert st["reflected"] > 0 and np.all(np.isfinite(img)), (acc, p, st)
        print("ok")
    """))


# ---- item 2: deep specular recursion ----------------------------------------------------------
FACING_MIRRORS = """
    import numpy as np, tracer as tr
    s = tr.Scene()
    quad = [[-10, -10, 0], [10, -10, 0], [10, 10, 0], [-10, 10, 0]]
    s.add_mesh(quad, [[0, 1, 2], [0, 2, 3]], material=tr.Mirror(1.0))
    s.add_mesh(np.add(quad, [0, 0, 1]), [[0, 2, 1], [0, 3, 2]], material=tr.Mirror(1.0))
    s.add_point_light((0, 0, 0.5), 1.0)
    cam = tr.Camera(origin=(0, 0, 0.5), target=(0, 0.01, 1.5))
"""


@pytest.mark.parametrize("threads", [1, 2])
def test_facing_mirrors_at_the_deepest_allowed_depth(threads):
    # Every bounce of two facing perfect mirrors is a stack frame of the C renderer: the
    # deepest allowed max_depth must run (on the core's own, large enough, thread stacks).
    assert_ok(run_child(FACING_MIRRORS + f"""
    from tracer.render import MAX_DEPTH
    st = {{}}
    tr.render(s, cam, 1, 1, max_depth=MAX_DEPTH, threads={threads}, stats=st, min_weight=0.0)
    assert st["reflected"] == MAX_DEPTH, st
    print("ok")
    """))


@pytest.mark.parametrize("depth", [MAX_DEPTH + 1, 11000, 2**31, 2**63, -1, 2.5, True])
def test_max_depth_beyond_the_limit_is_a_value_error(depth):
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1.0)
    with pytest.raises(ValueError, match=r"max_depth must be an integer in \[0, 1000\]"):
        tr.render(s, tr.Camera(), 2, 2, max_depth=depth)


def test_max_depth_limit_in_the_scene_file_and_on_the_command_line(tmp_path):
    from tracer.cli import main
    from tracer.sceneio import SceneFileError, load_scene
    scene = tmp_path / "deep.toml"
    scene.write_text(f"[render]\nmax_depth = {MAX_DEPTH + 1}\n[[spheres]]\n")
    with pytest.raises(SceneFileError, match=r"render.max_depth.*integer in \[0, 1000\]"):
        load_scene(scene)
    scene.write_text("[render]\nwidth = 2\nheight = 2\n[[spheres]]\n")
    with pytest.raises(SystemExit) as exc:
        main(["render", str(scene), "-o", str(tmp_path / "x.npy"), "--depth", "1001"])
    assert exc.value.code == 2
    assert main(["render", str(scene), "-o", str(tmp_path / "x.npy"), "--depth", "1000"]) == 0


# ---- item 3: Ctrl-C ------------------------------------------------------------------------------
INTERRUPTIBLE = """
    import sys, numpy as np, tracer as tr
    from tracer.shapes import icosphere
    V, F = icosphere(level=1, radius=3.0)
    s = tr.Scene()
    s.add_mesh(V, F, material=tr.Mirror(0.9))
    s.add_sphere((0, 0, 0), 1.0, material=tr.Glass(1.5))
    s.add_point_light((-1.5, 1.5, 1.0), 5.0)
    cam = tr.Camera((0, 0, 2.5), (0, 0, 0), (0, 1, 0), 60)
    O, D = np.full((400_000, 3), 10.0), np.ones((400_000, 3))   # rays that miss everything
    V, F = icosphere(level=4, radius=2.0, center=(100, 0, 0))   # 5120 triangles, outside the box
    s.add_mesh(V, F, material=tr.Diffuse(0.5))
    print("started", flush=True)
    try:
        {call}
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        sys.exit(3)
    print("finished", flush=True)
"""

SLOW_CALLS = {
    # A glass sphere in a closed mirror box with no pruning: the ray tree of one pixel has
    # about 2**80 rays.
    "render_1x1": "tr.render(s, cam, 1, 1, max_depth=80, min_weight=0.0)",
    "render_64x16_spp40000": "tr.render(s, cam, 64, 16, spp=40000, max_depth=80, min_weight=0.0)",
    # A shallow render, whose small ray trees the caller renders itself (polling between chunks of
    # pixels), of 25M pixels.
    "render_5000x5000_depth4": "tr.render(s, cam, 5000, 5000, max_depth=4)",
    # 2e9 ray-triangle tests.
    "intersect": "s.intersect(O, D, accel='brute')",
    "occluded": "s.occluded(O, D, accel='brute')",
}


@pytest.mark.parametrize("name", sorted(SLOW_CALLS))
def test_ctrl_c_stops_a_long_call_quickly(name):
    p = subprocess.Popen([sys.executable, "-c", textwrap.dedent(INTERRUPTIBLE).format(call=SLOW_CALLS[name])],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "started"
        time.sleep(1.0)
        sent = time.perf_counter()
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=10)
        latency = time.perf_counter() - sent
    finally:
        p.kill()
        p.wait()
    # KeyboardInterrupt reached the Python code, which exited with its own status; the whole
    # process was gone well within 2 s (measured: 0.04 to 0.1 s; the C core polls every 20 ms).
    assert p.returncode == 3 and "interrupted" in out, f"rc={p.returncode}\n{out}\n{err[-2000:]}"
    assert latency < 2.0, latency


def test_ctrl_c_in_the_cli_is_a_message_and_status_130(tmp_path):
    scene = tmp_path / "box.toml"
    scene.write_text(textwrap.dedent("""
        [render]
        width = 64
        height = 64
        spp = 10000
        max_depth = 80
        [materials.glass]
        type = "glass"
        [materials.mirror]
        type = "mirror"
        [[spheres]]
        material = "glass"
        [[spheres]]
        radius = 3.0
        tessellate = 80
        material = "mirror"
        [[lights]]
        position = [0.5, 0.5, 0.5]
        [camera]
        origin = [0, 0, 2.5]
    """))
    p = subprocess.Popen([sys.executable, "-m", "tracer.cli", "render", str(scene), "-o",
                          str(tmp_path / "box.npy"), "--threads", "1"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(2.0)
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=10)
    finally:
        p.kill()
        p.wait()
    assert p.returncode == 130 and "tracer: error: interrupted" in err, f"rc={p.returncode}\n{err}"
    assert "Traceback" not in err


# ---- item 12: thread counts ----------------------------------------------------------------------
def test_thread_counts_are_capped_at_the_cores_and_checked():
    from tracer.scene import _threads
    cores = os.cpu_count() or 1
    assert _threads(None) == cores and _threads(10**6) == cores and _threads(1) == 1
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1.0)
    s.add_point_light((2, 2, 2), 5.0)
    # Far more threads than cores: the same image, without starting a thread per chunk.
    t0 = time.perf_counter()
    many = tr.render(s, tr.Camera(), 64, 48, threads=10**6)
    assert time.perf_counter() - t0 < 5.0
    np.testing.assert_array_equal(many, tr.render(s, tr.Camera(), 64, 48, threads=1))
    for bad in (2**31, 2**63, 0, -1, True, 1.5, "2"):
        with pytest.raises(ValueError, match="threads must be None or an integer"):
            tr.render(s, tr.Camera(), 4, 4, threads=bad)
        with pytest.raises(ValueError, match="threads must be None or an integer"):
            s.intersect(np.zeros((1, 3)), np.ones((1, 3)), threads=bad)


def test_render_warns_about_a_black_image():
    """Issue 11 item 10: a render in which no camera ray reaches a lit surface says so."""
    import warnings

    from tracer.render import BlackImageWarning
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1.0)
    s.add_point_light((0, 3, 3), (10, 10, 10))
    with pytest.warns(BlackImageWarning, match="the image is black"):
        tr.render(s, tr.Camera(origin=(0, 0, 5), target=(0, 0, 10)), 8, 8)   # looking away
    with warnings.catch_warnings():
        warnings.simplefilter("error", BlackImageWarning)
        assert tr.render(s, tr.Camera(origin=(0, 0, 5)), 8, 8).any()

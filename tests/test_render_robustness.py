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

"""The `memory` and `build_memory` build statistics against the process's peak resident set.

`memory` counts what the accelerator keeps, `build_memory` its build's arrays at their largest
(issue 15: the octree's stat said 826 MB where the build peaked at 2.95 GB). Measured in a
fresh process (Linux: /proc/self/clear_refs resets the peak): the peak RSS growth over a build,
after the C scene exists, must lie within 20 % below and
15 % (plus 8 MiB of allocator slack) above the build_memory stat.
"""
import json
import os
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self"),
              pytest.mark.skipif("libasan" in os.environ.get("LD_PRELOAD", ""),
                                 reason="AddressSanitizer's allocator changes the resident set")]

SCRIPT = r"""
import json, sys
import tracer as tr

def status(key):
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith(key + ":"))

accel, precision = sys.argv[1], sys.argv[2]
s = tr.Scene()
s.add_sphere((0, 0, 0), 1.0, tessellate=300000)
s.build("brute", precision=precision)                   # the C scene, outside the measurement
before = status("VmRSS")
with open("/proc/self/clear_refs", "w") as f:           # the peak (VmHWM) starts again from here
    f.write("5")
st = s.build(accel, precision=precision)
after = status("VmHWM")
print(json.dumps({"growth": after - before, "memory": st["memory"], "build_memory": st["build_memory"]}))
"""


@pytest.mark.parametrize("accel, precision", [("bvh", "float32"), ("bvh", "float64"), ("octree", "float32"), ("octree", "float64")])
def test_build_memory_matches_the_peak_rss_growth(accel, precision):
    run = subprocess.run([sys.executable, "-c", SCRIPT, accel, precision], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    m = json.loads(run.stdout)
    assert 0 < m["memory"] < m["build_memory"], m
    assert 0.8 * m["build_memory"] <= m["growth"] <= 1.15 * m["build_memory"] + 8 * 2**20, m


def test_bounds_keep_no_float64_copy_of_a_float32_scene():
    import numpy as np

    import tracer as tr
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1.0, tessellate=2000)
    s.intersect(np.zeros((1, 3)), np.ones((1, 3)), precision="float32")
    lo, hi = s.bounds()
    assert np.all(lo < -0.99) and np.all(hi > 0.99)
    assert set(s._cores) == {32}                  # the float64 scene made for bounds() is gone
    s.intersect(np.zeros((1, 3)), np.ones((1, 3)), precision="float64")
    np.testing.assert_array_equal(s.bounds()[0], lo)


def test_a_float64_indexed_build_peaks_under_three_times_its_mesh_arrays():
    """Issue 15: the peak resident set of a float64 BVH build, from the mesh's arrays to the
    built BVH (the scene's copy of the arrays included), at most 3x the vertex and index arrays
    (1M triangles of a UV sphere, 24 bytes a triangle: shared vertices are the hard case). The
    top of the tree is partitioned in place (accel_bvh.c, partition_top): with a second array of
    build records the peak was 3.7x."""
    code = r"""
import ctypes, json
import tracer as tr

def status(key):
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith(key + ":"))

m = tr.Scene()
m.add_sphere((0, 0, 0), 1.0, tessellate=1_000_000)
V, F = m.mesh(0)
del m
ctypes.CDLL("libc.so.6").malloc_trim(0)   # the pages freed above would hide the growth
before = status("VmRSS")
with open("/proc/self/clear_refs", "w") as f:
    f.write("5")
s = tr.Scene()
s.add_mesh(V, F)
st = s.build("bvh", precision="float64", leaves="indexed")
print(json.dumps({"peak": status("VmHWM") - before, "raw": V.nbytes + F.nbytes, "triangles": len(F)}))
"""
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    m = json.loads(run.stdout)
    assert m["triangles"] > 900_000
    assert m["peak"] <= 3 * m["raw"], (m, m["peak"] / m["raw"])

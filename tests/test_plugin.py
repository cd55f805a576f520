"""Accelerators from other packages: the example plugin (examples/accelerator-plugin, which CI
installs: .ci/run) and what the loader refuses. Marked `plugin`: with CI set, a skip here is a
failure (tests/conftest.py)."""
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest

import tracer as tr
from test_accelerators import PRECISIONS, assert_same_hits
from util import axis_rays, random_rays, random_scene

pytestmark = pytest.mark.plugin
EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "accelerator-plugin"
installed = pytest.mark.skipif("median_bvh" not in tr.accelerators(),
                               reason="the example plugin is not installed "
                                      "(pip install examples/accelerator-plugin)")


@installed
@pytest.mark.parametrize("precision", PRECISIONS)
def test_example_plugin_is_listed_and_agrees_with_brute_force(precision):
    assert tr.accelerator_params("median_bvh")["leaf_size"] == {
        "type": "int", "default": 4, "range": (1, 64), "choices": None, "doc": "most primitives in a leaf"}
    scene = random_scene(4)
    scene.add_sphere((1e300, 0, 0), 1e299)              # unbounded in float32
    O, D = random_rays(104, 3000)
    _, got = assert_same_hits(scene, O, D, "median_bvh", precision, "random rays", stats=True)
    assert got.prims_tested.mean() < scene.intersect(O, D, accel="brute", stats=True).prims_tested.mean()
    O, D = axis_rays()
    assert_same_hits(scene, O, D, "median_bvh", precision, "axis rays", accel_params={"leaf_size": 1})
    O, D = random_rays(204, 2000)
    rng = np.random.default_rng(4)
    tnear, tfar = rng.uniform(-3, 1, len(O)), rng.uniform(1, 4, len(O))
    assert_same_hits(scene, O, D, "median_bvh", precision, "[tnear, tfar]", tnear=tnear, tfar=tfar)
    np.testing.assert_array_equal(
        scene.occluded(O, D, tnear=tnear, tfar=tfar, accel="median_bvh", precision=precision),
        scene.occluded(O, D, tnear=tnear, tfar=tfar, accel="brute", precision=precision))
    assert scene.build("median_bvh", precision=precision)["nodes"] >= 1
    scene.add_point_light((2, 4, 3), intensity=30)
    cam = tr.Camera((0, 1, 5), (0, 0, 0), (0, 1, 0), 40)
    np.testing.assert_array_equal(tr.render(scene, cam, 24, 16, accel="median_bvh", precision=precision),
                                  tr.render(scene, cam, 24, 16, accel="brute", precision=precision))


def _build_variant(tmp, module, edits, accel_name):
    """Compiles a copy of the example under another module name, with `edits` applied to its
    source, and writes a dist-info whose entry point names it (as pip would)."""
    src = (EXAMPLE / "median_bvh.c").read_text().replace("tracer_median_bvh", module)
    src = src.replace('"median_bvh", "median-split', f'"{accel_name}", "median-split')
    for old, new in edits:
        assert old in src, old
        src = src.replace(old, new)
    c = tmp / f"{module}.c"
    c.write_text(src)
    so = tmp / f"{module}{sysconfig.get_config_var('EXT_SUFFIX')}"
    run = subprocess.run(["gcc", "-std=c11", "-O1", "-shared", "-fPIC", f"-I{tr.get_include()}",
                          f"-I{sysconfig.get_paths()['include']}", str(c), "-o", str(so)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    dist = tmp / f"{module}-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {module.replace('_', '-')}\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[tracer.accelerators]\n{accel_name} = {module}:median_bvh\n")


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no gcc")
def test_loader_refuses_taken_names_abi_mismatch_and_malformed_tables(tmp_path):
    _build_variant(tmp_path, "plugin_shadow", [], "bvh")
    _build_variant(tmp_path, "plugin_copy", [], "median_copy")
    _build_variant(tmp_path, "plugin_copy2", [], "median_copy")
    _build_variant(tmp_path, "plugin_abi", [("    TR_PLUGIN_HEAD,\n", "    999, { sizeof(tr_plugin), sizeof(tr_counters), sizeof(tr_ray_f64) },\n")],
                   "median_abi")
    _build_variant(tmp_path, "plugin_stale", [("    TR_PLUGIN_HEAD,\n", "    TR_ACCEL_ABI_VERSION, { 80, 32, 100 },\n")],
                   "median_stale")
    _build_variant(tmp_path, "plugin_table", [("    TR_PARAM_END\n", '    { "leaf_size", TR_PARAM_INT, 4, 1, 8, NULL, "" },\n    TR_PARAM_END\n')],
                   "median_table")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    env.pop("TRACER_STRICT_PLUGINS", None)
    code = ("import warnings; warnings.simplefilter('always')\n"
            "import numpy as np, tracer as tr\n"
            "print('ACCELS', tr.accelerators())\n"
            "s = tr.Scene(); s.add_sphere((0, 0, -3), 1.0)\n"
            "print('HIT', s.intersect([[0, 0, 0]], [[0, 0, -1]], accel='median_copy').t[0])\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert run.returncode == 0, run.stderr[-3000:]
    accels = eval(run.stdout.split("ACCELS ", 1)[1].splitlines()[0])
    assert accels.count("bvh") == 1 and accels.count("median_copy") == 1
    assert "median_abi" not in accels and "median_table" not in accels and "median_stale" not in accels
    assert "HIT 2.0" in run.stdout
    err = run.stderr
    assert "plugin from plugin-shadow not loaded" in err and "'bvh' is already registered (built-in)" in err
    assert "plugin from plugin-copy" in err and "'median_copy' is already registered (package plugin-copy" in err
    assert "plugin from plugin-abi not loaded" in err and "built against tracer accelerator ABI 999" in err
    assert "plugin from plugin-stale not loaded" in err and "built against another copy of tracer/accel.h" in err
    assert "plugin from plugin-table not loaded" in err and "parameter 1 ('leaf_size') appears twice" in err
    # Strict: the first refused plugin is an error at import, naming its package.
    run = subprocess.run([sys.executable, "-c", "import tracer"], capture_output=True, text=True,
                         timeout=120, env={**env, "TRACER_STRICT_PLUGINS": "1"})
    assert run.returncode != 0 and "RuntimeError: tracer: accelerator plugin from plugin-" in run.stderr
    assert "Segmentation" not in run.stderr

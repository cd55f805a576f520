"""The `tracer` command: render to .png, .exr and .npy, overrides, exit status 2 with the file
and key on a bad scene (`check`: tests/test_check_cli.py)."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tracer import cli
from tracer.imageio import read_image, read_png_srgb8, to_srgb8

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "experiments" / "scenes"


def tracer_command(*args, cwd=None):
    """Run `python -m tracer.cli ARGS` in a child process (as the `tracer` script does)."""
    path = os.pathsep.join(p for p in [str(ROOT), os.environ.get("PYTHONPATH")] if p)
    env = dict(os.environ, PYTHONPATH=path)
    return subprocess.run([sys.executable, "-m", "tracer.cli", *map(str, args)], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=120)


def test_render_writes_png_exr_and_npy_of_the_same_image(tmp_path):
    outputs = {}
    for suffix in (".npy", ".exr", ".png"):
        out = tmp_path / f"six{suffix}"
        run = tracer_command("render", SCENES / "six_spheres.toml", "-o", out,
                             "--size", "32x24", "--spp", "1", "--threads", "1")
        assert run.returncode == 0, run.stderr
        summary = run.stdout.strip().splitlines()[-1]
        for part in ("32x24", "spp 1", "bvh", str(out)):
            assert part in summary, summary
        outputs[suffix] = out
    linear = np.load(outputs[".npy"])
    assert linear.shape == (24, 32, 3) and linear.dtype == np.float32
    assert linear.max() > 0.05, "the shipped scene rendered (nearly) black"
    # The render is deterministic, so the three files hold the same image.
    np.testing.assert_array_equal(read_image(outputs[".exr"]), linear)
    np.testing.assert_array_equal(read_png_srgb8(outputs[".png"]), to_srgb8(linear))


def test_command_line_overrides_the_render_table(tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text("[render]\nwidth = 300\nheight = 200\nspp = 16\nmax_depth = 9\n"
                     "[[spheres]]\n[[lights]]\nposition = [0, 3, 3]\nintensity = 10\n")
    out = tmp_path / "s.npy"
    run = tracer_command("render", scene, "-o", out, "--size", "12x8", "--spp", "4",
                         "--depth", "0", "--precision", "float32", "--accel", "brute")
    assert run.returncode == 0, run.stderr
    assert np.load(out).shape == (8, 12, 3)
    assert "12x8, spp 4, depth 0, brute float32" in run.stdout


def test_accel_param_reaches_the_accelerator(tmp_path):
    # The octree's max_depth, which `--depth` (the render's max_depth) cannot be confused with.
    out = tmp_path / "o.npy"
    images = []
    for args in ([], ["--accel-param", "max_depth=1", "--accel-param", "max_objects=2"]):
        run = tracer_command("render", SCENES / "six_spheres.toml", "-o", out, "--size", "16x12",
                             "--spp", "1", "--accel", "octree", "--depth", "3", *args)
        assert run.returncode == 0, run.stderr
        assert "depth 3, octree" in run.stdout
        images.append(np.load(out))
    np.testing.assert_array_equal(images[0], images[1])


def test_tessellate_switches_the_paper_scene_to_polygons(tmp_path):
    # One switch: the same file rendered analytic and as meshes of about N triangles each.
    out_a, out_t = tmp_path / "a.npy", tmp_path / "t.npy"
    for out, extra in ((out_a, ()), (out_t, ("--tessellate", "200"))):
        run = tracer_command("render", SCENES / "paper_scene.toml", "-o", out, "--size", "24x18", *extra)
        assert run.returncode == 0, run.stderr
    from tracer.sceneio import load_scene
    analytic, _, _ = load_scene(SCENES / "paper_scene.toml")
    meshes, _, _ = load_scene(SCENES / "paper_scene.toml", tessellate=200)
    assert {g.kind for g in analytic.geometries} > {"mesh"}
    assert {g.kind for g in meshes.geometries} == {"mesh"}
    a, t = np.load(out_a), np.load(out_t)
    assert a.max() > 0.05 and t.max() > 0.05 and not np.array_equal(a, t)


def test_default_output_is_the_scene_name_as_png(tmp_path):
    scene = tmp_path / "tiny.toml"
    scene.write_text("[render]\nwidth = 4\nheight = 3\n[[spheres]]\n")
    run = tracer_command("render", scene, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert read_image(tmp_path / "tiny.png").shape == (3, 4, 3)


@pytest.mark.parametrize("text, key", [
    ("[[spheres]]\nradius = -2\n", "spheres[0].radius"),
    ("[[spheres]\n", "invalid TOML"),
    ("[[meshes]]\nfile = 'gone.obj'\n", "meshes[0].file"),
])
def test_bad_scene_file_exits_2_naming_file_and_key(tmp_path, text, key):
    scene = tmp_path / "broken.toml"
    scene.write_text(text)
    run = tracer_command("render", scene, "-o", tmp_path / "out.png")
    assert run.returncode == 2
    assert str(scene) in run.stderr and key in run.stderr, run.stderr
    assert "Traceback" not in run.stderr
    assert not (tmp_path / "out.png").exists()


@pytest.mark.parametrize("args, message", [
    (["--spp", "3"], "spp must be a square"),
    (["--accel", "nope"], "valid: "),
    (["--size", "12by8"], "expected WIDTHxHEIGHT"),
    (["--depth", "-1"], "integer in [0, 1000]"),
    (["--depth", "99999999999"], "integer in [0, 1000]"),
    (["--threads", "99999999999"], "threads must be None or an integer"),
    (["-o", "out.jpg"], "valid: .png"),
    (["--accel", "octree", "--accel-param", "max_depth=x"], "max_depth must be an integer"),
    (["--accel-param", "leaf_size"], "NAME=VALUE"),
    (["--accel", "grid", "--accel-param", "cells=3"], "valid: resolution"),
])
def test_bad_option_exits_2_with_a_message(tmp_path, args, message):
    scene = tmp_path / "s.toml"
    scene.write_text("[render]\nwidth = 4\nheight = 3\n[[spheres]]\n")
    run = tracer_command("render", scene, *args, cwd=tmp_path)
    assert run.returncode == 2
    assert message in run.stderr, run.stderr
    assert "Traceback" not in run.stderr

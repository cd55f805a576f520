"""`tracer check` as a command (arguments, exit statuses 0/1/2/3, --accel-param, big scenes)
and the feedback of `tracer render` (an unwritable output, a black image). The core does not
import the reference package, and reference.check does not import tracer.cli."""
import os
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from tracer import cli

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "experiments" / "scenes"


def tracer_command(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "tracer.cli", *map(str, args)], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=120)


def test_no_import_circle_between_cli_and_reference():
    code = ("import sys, tracer, tracer.cli\n"
            "assert not [m for m in sys.modules if m.split('.')[0] == 'reference'], 'core'\n"
            "del sys.modules['tracer.cli']\n"
            "import reference.check\n"
            "assert 'tracer.cli' not in sys.modules, 'reference.check imports tracer.cli'\n")
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=60, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert run.returncode == 0, run.stderr


def test_check_help_needs_no_reference_package(tmp_path):
    run = tracer_command("check", "--help", cwd=tmp_path)
    assert run.returncode == 0 and "--accel-param" in run.stdout and "3 incomplete" in run.stdout


def fake_check(monkeypatch, result=None, error=None):
    """Replace reference.check with a stub; returns the calls' keyword arguments."""
    calls = []
    module = types.ModuleType("reference.check")

    def check_scene(scene, camera, width, height, **kwargs):
        calls.append(dict(kwargs, width=width, height=height))
        if error:
            raise error
        return result

    module.check_scene = check_scene
    module.format_report = lambda r: "REPORT"
    monkeypatch.setattr(cli, "reference_check", lambda: module)
    return calls


@pytest.mark.parametrize("result, status", [
    (dict(ok=True, images=[{}]), 0),
    (dict(ok=False, images=[{}]), 1),
    (dict(ok=True, images=[]), 3),          # hits agree, but no image was compared
])
def test_check_exit_status(monkeypatch, tmp_path, capsys, result, status):
    calls = fake_check(monkeypatch, result)
    args = ["check", str(SCENES / "six_spheres.toml"), "-o", str(tmp_path / "out"),
            "--size", "8x6", "--accel", "bvh", "grid"]
    assert cli.main(args) == status
    assert "REPORT" in capsys.readouterr().out
    assert calls[0]["accels"] == ["bvh", "grid"]
    assert (calls[0]["width"], calls[0]["height"]) == (8, 6)


def test_check_without_the_reference_is_status_3(monkeypatch, tmp_path, capsys):
    from reference import MissingReference
    fake_check(monkeypatch, error=MissingReference("embreex", "the hit check"))
    assert cli.main(["check", str(SCENES / "six_spheres.toml"), "-o", str(tmp_path)]) == 3
    err = capsys.readouterr().err
    assert "embreex" in err and "pip install" in err

    def missing():
        raise ModuleNotFoundError("No module named 'reference'", name="reference")
    monkeypatch.setattr(cli, "reference_check", missing)
    assert cli.main(["check", str(SCENES / "six_spheres.toml"), "-o", str(tmp_path)]) == 3
    assert "missing module: reference" in capsys.readouterr().err


def test_check_accel_param_goes_to_the_accelerators_that_have_it(monkeypatch, tmp_path, capsys):
    calls = fake_check(monkeypatch, dict(ok=True, images=[{}]))
    scene = str(SCENES / "six_spheres.toml")
    assert cli.main(["check", scene, "-o", str(tmp_path), "--accel", "bvh", "grid",
                     "--accel-param", "resolution=8"]) == 0
    assert calls[0]["accel_params"] == {"bvh": {}, "grid": {"resolution": 8}}
    assert cli.main(["check", scene, "-o", str(tmp_path), "--accel", "bvh",
                     "--accel-param", "resolution=8"]) == 2
    assert "no checked accelerator has it" in capsys.readouterr().err
    assert cli.main(["check", scene, "-o", str(tmp_path), "--accel", "grid",
                     "--accel-param", "resolution=x"]) == 2
    assert "must be an integer" in capsys.readouterr().err
    assert cli.main(["check", scene, "-o", str(tmp_path), "--accel-param", "resolution"]) == 2
    assert "must be NAME=VALUE" in capsys.readouterr().err
    assert len(calls) == 1


def test_check_refuses_an_output_that_is_a_file(monkeypatch, tmp_path, capsys):
    calls = fake_check(monkeypatch, dict(ok=True, images=[{}]))
    (tmp_path / "file").write_text("")
    assert cli.main(["check", str(SCENES / "six_spheres.toml"), "-o",
                     str(tmp_path / "file")]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert cli.main(["check", str(SCENES / "six_spheres.toml"), "-o",
                     str(tmp_path / "file" / "sub")]) == 2
    assert "file is not a folder" in capsys.readouterr().err and not calls


def test_render_checks_the_output_before_rendering(tmp_path):
    run = tracer_command("render", SCENES / "six_spheres.toml", "-o", tmp_path / "no" / "x.png",
                         cwd=tmp_path)
    assert run.returncode == 2 and "no folder" in run.stderr and "Traceback" not in run.stderr
    (tmp_path / "d.png").mkdir()
    run = tracer_command("render", SCENES / "six_spheres.toml", "-o", tmp_path / "d.png")
    assert run.returncode == 2 and "it is a folder" in run.stderr


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_render_refuses_a_read_only_folder(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o555)
    run = tracer_command("render", SCENES / "six_spheres.toml", "-o", ro / "x.png")
    assert run.returncode == 2 and "not writable" in run.stderr


@pytest.mark.parametrize("text, warning", [
    ("[camera]\ntarget = [0, 0, 10]\n[[lights]]\nposition = [0, 2, 0]\n[[spheres]]\n",
     "no camera ray hits anything"),
    ("[[spheres]]\n", "no light reaches"),
    ("[[lights]]\nposition = [0, 3, 3]\nintensity = 20\n[[spheres]]\n", None),
])
def test_render_warns_about_a_black_image(tmp_path, text, warning):
    (tmp_path / "s.toml").write_text("[render]\nwidth = 8\nheight = 6\n" + text)
    run = tracer_command("render", tmp_path / "s.toml", "-o", tmp_path / "s.npy")
    assert run.returncode == 0, run.stderr
    if warning:
        assert f"warning: the image is black: {warning}" in run.stderr
        assert not np.load(tmp_path / "s.npy").any()
    else:
        assert "warning" not in run.stderr


def test_diff_image_panels_are_labelled(tmp_path):
    from reference import compare
    from tracer.imageio import read_png_srgb8
    img = np.full((6, 8, 3), 0.5, np.float32)
    path = compare.diff_image(img, img, tmp_path / "d.png", zoom=4)
    png = read_png_srgb8(path)
    strip = compare.label_strip("TRACER", 32)
    assert png.shape == (6 * 4 + strip.shape[0], 3 * 32 + 2 * 8, 3)
    assert np.array_equal(png[:strip.shape[0], :32], strip)
    assert (strip == 220).any() and not np.array_equal(strip, compare.label_strip("MITSUBA", 32))


@pytest.mark.reference
def test_big_scenes_subsample_brute_force_and_say_so(tmp_path, monkeypatch, capsys):
    pytest.importorskip("embreex")
    pytest.importorskip("mitsuba")
    from reference import check
    monkeypatch.setattr(check, "SLOW_PRIMS", 100)
    monkeypatch.setattr(check, "SLOW_TESTS", 300 * 400)     # 300 rays of a 400-triangle sphere
    (tmp_path / "s.toml").write_text("[[lights]]\nposition = [2, 4, 3]\nintensity = 30\n"
                                     "[[spheres]]\ntessellate = 400\n")
    from tracer.sceneio import load_scene
    scene, camera, _ = load_scene(tmp_path / "s.toml")
    result = check.check_scene(scene, camera, 16, 12, spp=1, accels=["brute", "bvh"],
                               n_rays=256, out_dir=tmp_path, progress=True)
    bar = capsys.readouterr().err
    assert "tracer check" in bar and "4/4" in bar and "image bvh float64" in bar   # last step
    rows = {r["accel"]: r for r in result["hits"]}
    assert rows["brute"]["subsampled"] and rows["brute"]["rays"] == 300
    assert not rows["bvh"]["subsampled"] and rows["bvh"]["rays"] == 256 + 16 * 12
    assert [r["accel"] for r in result["images"]] == ["bvh"]
    report = check.format_report(result)
    assert "left out: brute" in report and "on 300 of 448 rays" in report and result["ok"]

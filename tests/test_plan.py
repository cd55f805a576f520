"""tracer.plan: the cheapest configuration within an error target, verified (docs/plan.md)."""
import importlib
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import tracer as tr
from tracer.plan import ciede2000, delta_e_2000, linear_srgb_to_lab, planned_toml
from tracer.sceneio import load_scene

ROOT = Path(__file__).resolve().parents[1]
W, H = 128, 96          # proxy 64x48

LIGHTS = """
[[lights]]
position = [3, 5, 4]
intensity = 60
[[planes]]
size = 10
material = "floor"
[materials.floor]
albedo = 0.7
[materials.red]
albedo = [0.8, 0.2, 0.2]
[materials.chrome]
type = "mirror"
reflectance = 0.9
"""
CAMERA = """
[camera]
origin = [0, 2, 5]
target = [0, 0.5, 0]
"""


def tracer_command(*args, cwd=None, timeout=300):
    """`python -m tracer.cli ARGS` in a child process, with this checkout's tracer."""
    path = os.pathsep.join(p for p in [str(ROOT), os.environ.get("PYTHONPATH")] if p)
    return subprocess.run([sys.executable, "-m", "tracer.cli", *map(str, args)], cwd=cwd,
                          env=dict(os.environ, PYTHONPATH=path), capture_output=True, text=True,
                          timeout=timeout)


def write_scene(tmp_path, body, name="scene.toml", render="spp = 1\nmax_depth = 3\n"):
    path = tmp_path / name
    path.write_text(f"[render]\nwidth = {W}\nheight = {H}\n{render}" + CAMERA + LIGHTS
                    + textwrap.dedent(body))
    return path


SUPER = """
[[superellipsoids]]
center = [-0.8, 0.6, 0]
radii = 0.6
e1 = 0.3
e2 = 0.3
material = "red"
"""
SPHERE = """
[[spheres]]
center = [0.8, 0.6, 0]
radius = 0.6
material = "{}"
"""


def plan_file(path, **kw):
    scene, camera, settings = load_scene(path)
    kw = {"spp": settings["spp"], "max_depth": settings["max_depth"], "budget_s": 120, **kw}
    return tr.plan(scene, camera, settings["width"], settings["height"], **kw)


def test_ciede2000_matches_colour_science():
    compare = pytest.importorskip("reference.compare")
    pytest.importorskip("colour")
    rng = np.random.default_rng(3)
    a = rng.uniform(0, 1.2, (40, 30, 3)) ** 2
    b = np.clip(a + rng.normal(0, 0.05, a.shape), 0, None)
    b[:5] = a[:5]                                  # identical pixels give 0
    b[5:8] = rng.uniform(0, 1, (3, 30, 3))         # and large differences
    assert np.allclose(linear_srgb_to_lab(a), compare.linear_srgb_to_lab(a), atol=1e-9)
    ours, theirs = delta_e_2000(b, a), compare.delta_e_2000(b, a)
    assert np.abs(ours - theirs).max() < 1e-9
    assert ours[:5].max() == 0 and ours[5:8].max() > 5


def test_ciede2000_sharma_reference_pairs():
    # Sharma, Wu & Dalal (2005), table 1: pairs 1, 7, 17 and 34 with their published values.
    lab1 = [[50, 2.6772, -79.7751], [50, 0, 0], [50, 2.5, 0], [2.0776, 0.0795, -1.135]]
    lab2 = [[50, 0, -82.7485], [50, -1, 2], [73, 25, -18], [0.9033, -0.0636, -0.5514]]
    expected = [2.0425, 2.3669, 27.1492, 0.9082]
    assert np.allclose(ciede2000(lab1, lab2), expected, atol=1e-4)


def test_plan_meets_target_verified(tmp_path):
    path = write_scene(tmp_path, SUPER + SPHERE.format("chrome"))
    p = plan_file(path, max_error=1.0)
    assert p.met, p.message
    assert p.measured_error <= 1.0
    assert p.reference["max_depth"] == 3 and p.reference["min_weight"] == 0
    kinds = {g: p.config["shapes"].get(g) for g in (1, 2)}
    assert kinds[2] is None                      # the sphere stays analytic
    assert p.renders["full"] >= 2 and p.renders["proxy"] > 0
    assert any(q["on_front"] for q in p.front)
    assert {r["knob"] for r in p.revert} == {c[0] for c in p.choices}
    assert "verified" in p.table()


def test_scene_without_specular_surfaces_gets_depth_0(tmp_path):
    path = write_scene(tmp_path, SUPER + SPHERE.format("red"))
    p = plan_file(path, max_error=1.0)
    assert p.reference["max_depth"] == 0 and p.config["max_depth"] == 0
    assert not any(c[0] in ("max_depth", "min_weight") for c in p.choices)
    assert p.met


def test_spheres_only_stay_analytic(tmp_path):
    spheres = SPHERE.format("red") + SPHERE.format("chrome").replace("0.8, 0.6", "-0.8, 0.6")
    p = plan_file(write_scene(tmp_path, spheres), max_error=2.0)
    assert p.config["shapes"] == {}
    assert p.met


def test_unmeetable_within_budget_is_clear_and_fails(tmp_path):
    path = write_scene(tmp_path, SUPER)
    p = plan_file(path, max_error=0.5, budget_s=0)
    assert not p.met and p.measured_error is None
    assert "not met within the budget of 0 s" in p.message
    assert "best configuration found: reference" in p.message
    assert "proxy de2000_mean 0, not verified" in p.message        # the best found, its error
    out = tracer_command("plan", path, "--budget-s", "0", "-o", tmp_path / "p.toml", cwd=tmp_path)
    assert out.returncode == 1
    assert "not met within the budget" in out.stderr and "Traceback" not in out.stderr
    assert "best configuration found: reference, proxy de2000_mean 0" in out.stderr
    assert "chosen: reference" in out.stdout                 # the table of the best found
    load_scene(tmp_path / "p.toml")                           # and it is written


def test_every_verified_candidate_missing_reports_the_best_with_its_verified_error(
        tmp_path, monkeypatch):
    # Every full-size check misses by 5: the plan is not met, and its message names the best
    # configuration verified (the lowest error) with that verified error.
    planner = importlib.import_module("tracer.plan")
    error = planner._Search.error
    monkeypatch.setattr(planner._Search, "error", lambda self, cfg, image, size: error(
        self, cfg, image, size) + (5.0 if size == self.full and len(self.reference) == 2 else 0))
    p = plan_file(write_scene(tmp_path, SUPER + SPHERE.format("chrome")), max_error=1.0)
    assert not p.met and len(p.verified) >= 2
    assert p.measured_error == min(v["error"] for v in p.verified) >= 5
    assert f"verified de2000_mean {p.measured_error:.3g}" in p.message
    assert "best configuration found: " + planner.describe(p.config, p.reference) in p.message


def test_planned_file_renders_with_tracer_render_and_gives_the_reported_error(tmp_path):
    path = write_scene(tmp_path, SUPER + SPHERE.format("chrome"))
    p = plan_file(path, max_error=1.0)
    assert p.met
    planned = tmp_path / "out" / "planned.toml"
    planned.parent.mkdir()
    planned.write_text(planned_toml(p, path, planned))
    text = planned.read_text()
    assert "# Choices" in text
    for gid, (n, smooth) in p.config["shapes"].items():
        assert f"tessellate = {n}" in text
    out = tracer_command("render", planned, "-o", tmp_path / "planned.npy", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    image = np.load(tmp_path / "planned.npy")
    assert np.array_equal(image, p.image)          # deterministic: the verified image itself
    err = float(delta_e_2000(image, p.reference_image).mean())
    assert err == pytest.approx(p.measured_error, rel=1e-12, abs=1e-12)


def test_cli_plan_writes_a_scene_and_exits_0(tmp_path):
    path = write_scene(tmp_path, SUPER, render="")       # spp free: searched
    out = tracer_command("plan", path, "--max-error", "2", "--metric", "de2000_p99",
                         "-o", tmp_path / "p.toml", cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "verified: de2000_p99" in out.stdout and "front" in out.stdout
    load_scene(tmp_path / "p.toml")
    assert "spp = " in (tmp_path / "p.toml").read_text()


def test_hit_rate_metric(tmp_path):
    p = plan_file(write_scene(tmp_path, SUPER), max_error=1.0, metric="hit_rate")
    assert p.met and 0 <= p.measured_error <= 1.0


@pytest.mark.parametrize("kw, message", [
    ({"metric": "rmse"}, "metric must be one of"),
    ({"max_error": -1}, "max_error must be a finite number >= 0"),
    ({"budget_s": -1}, "budget_s must be"),
    ({"spp": 3}, "spp must be None"),
])
def test_bad_arguments(kw, message):
    scene = tr.Scene()
    scene.add_sphere()
    with pytest.raises(ValueError, match=message):
        tr.plan(scene, tr.Camera(), 32, 24, **kw)


def test_scene_file_min_weight_and_accel_params(tmp_path):
    path = write_scene(tmp_path, SPHERE.format("red"),
                       render='min_weight = 0.01\naccel = "grid"\n'
                              'accel_params = { resolution = 8 }\n')
    _, _, settings = load_scene(path)
    assert settings["min_weight"] == 0.01 and settings["accel_params"] == {"resolution": 8}
    bad = write_scene(tmp_path, SPHERE.format("red"), name="bad.toml",
                      render="accel_params = { leaf = 8 }\n")
    with pytest.raises(ValueError, match=r"render.accel_params.leaf: not a parameter of 'bvh'; "
                                         r"valid: leaf_size, bins, leaves"):
        load_scene(bad)


@pytest.mark.parametrize("args, message", [
    (["--max-error", "-1"], "max_error must be a finite number >= 0, got -1.0"),
    (["--budget-s", "-2"], "budget_s must be a number of seconds >= 0"),
])
def test_cli_plan_bad_arguments_exit_2(tmp_path, args, message):
    path = write_scene(tmp_path, SPHERE.format("red"))
    out = tracer_command("plan", path, *args, cwd=tmp_path)
    assert out.returncode == 2 and message in out.stderr and "Traceback" not in out.stderr


def test_cli_plan_missing_scene_exits_2(tmp_path):
    out = tracer_command("plan", tmp_path / "nope.toml", cwd=tmp_path)
    assert out.returncode == 2 and "no such scene file" in out.stderr


def test_experiment_writes_one_verified_row_per_scene_and_target(tmp_path):
    from experiments import plan as experiment
    from experiments.common import SCENES
    experiment.run(True, tmp_path, scale=0.15, targets=[2.0])
    text = (tmp_path / "plan.md").read_text()
    assert "**Headline:**" in text and "Targets missed after verification" in text
    rows = [line for line in (tmp_path / "plan.csv").read_text().splitlines()
            if line and not line.startswith("#")]
    assert len(rows) == 1 + len(list(SCENES.glob("*.toml")))
    assert all(",yes," in r for r in rows[1:]), rows


def test_a_verified_miss_steps_back_along_the_walk(tmp_path, monkeypatch):
    # Make every full-size check of a non-reference state miss: the planner must step back to
    # the reference (error 0), report each check, and still meet the target.
    planner = importlib.import_module("tracer.plan")     # tr.plan is the function
    error = planner._Search.error

    def pessimistic(self, cfg, image, size):
        e = error(self, cfg, image, size)
        return e + 5.0 if size == self.full and cfg != self.reference_cfg else e

    monkeypatch.setattr(planner._Search, "error", pessimistic)
    monkeypatch.setattr(planner._Search, "reference_cfg", None, raising=False)
    orig = planner._Search.set_reference

    def remember(self, cfg, size):
        self.reference_cfg = cfg
        return orig(self, cfg, size)

    monkeypatch.setattr(planner._Search, "set_reference", remember)
    p = plan_file(write_scene(tmp_path, SUPER + SPHERE.format("chrome")), max_error=1.0)
    assert len(p.verified) >= 2 and all(v["error"] > 1.0 for v in p.verified[:-1])
    assert p.met and p.measured_error == 0.0 and p.config["shapes"] == {}
    assert p.verified[-1]["label"] == "reference"


def test_proxy_size_is_a_fixed_small_share_of_the_pixels_within_bounds():
    from tracer.plan import proxy_size
    assert proxy_size(320, 240) == (80, 60)            # 1/16 of the pixels
    assert proxy_size(128, 96) == (43, 32)             # at least about 40x30
    assert proxy_size(1280, 960) == (80, 60)           # at most about 80x60
    assert proxy_size(40, 30) == (40, 30)              # small images are their own proxy


def test_the_search_bisects_the_ladders_and_renders_no_sphere_mesh(tmp_path, monkeypatch):
    # Spheres: one cost probe each at the coarsest mesh, decided by the counters (it saves
    # nothing), so no mesh is rendered. The monotone ladders are bisected: max_depth 3..0 (4
    # rungs) costs at most 2 proxy renders, min_weight (5 rungs) at most 3.
    planner = importlib.import_module("tracer.plan")
    rendered, run = [], planner._Search.run
    monkeypatch.setattr(planner._Search, "run", lambda self, cfg, size, *a, **k: (
        rendered.append((cfg, size)) or run(self, cfg, size, *a, **k)))
    spheres = SPHERE.format("red") + SPHERE.format("chrome").replace("0.8, 0.6", "-0.8, 0.6")
    p = plan_file(write_scene(tmp_path, spheres), max_error=1.0)
    assert p.config["shapes"] == {} and p.met
    assert p.renders["probes"] == 2
    assert not any(cfg["shapes"] for cfg, _ in rendered)           # no mesh rendered
    ref = p.reference

    def alone(key):          # distinct proxy states that differ from the reference in key only
        return {cfg[key] for cfg, size in rendered if size == p.proxy_size and cfg[key] != ref[key]
                and all(cfg[k] == ref[k] for k in ref if k != key)}

    assert 1 <= len(alone("max_depth")) <= 2 and 1 <= len(alone("min_weight")) <= 3


def test_experiment_size_grows_until_a_reference_lasts_min_reference_s():
    from experiments import plan as experiment
    from experiments.common import SCENES
    scene, camera, st = load_scene(SCENES / "six_spheres.toml")
    small = experiment.plan_size(scene, camera, st, st["spp"], dict(scale=0.1, min_reference_s=0))
    assert small == (32, 24)
    big = experiment.plan_size(scene, camera, st, st["spp"], dict(scale=0.1, min_reference_s=0.05))
    assert big[0] > 32 and abs(big[0] / big[1] - 4 / 3) < 0.05

"""Smoke tests of the reproduction experiments (experiments/: speedup, primitives, claims,
tradeoffs, index): each runs at a tiny size into a temporary folder, and its tables must have
the promised columns and sane values (times positive, speedups finite, every check against
brute force counted, and zero disagreements for the schemes that are exact by design). A broken
experiment then fails here rather than in the next reproduction.

The sizes are far too small for the numbers to mean anything; only their form is checked.
Then the runner: the experiments loop over the registry (common.configurations), and on a
Dask LocalCluster of 2 processes give the same deterministic columns as in this process.
"""
from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import tracer as tr
from experiments import (bench_core, claims, common, cost_model, graph1, index, octree_strength,
                         primitives, quadrant_planes, speedup, tradeoffs)
from experiments.__main__ import EXPERIMENTS

ROOT = Path(__file__).resolve().parent.parent

TINY = {
    "speedup": dict(tessellate=30, width=12, height=9, repeats=1, check_rays=150, min_time=0.0,
                    scaling_n=[100, 1000], scaling_size=(10, 8), scaling_budget=2e4, scaling_repeats=1,
                    scaling_check=40),
    "octree_strength": dict(tessellate=30, width=12, height=9, max_objects=[1, 8, "N"], max_depths=[1, 3, 10],
                            repeats=2, min_time=0.0, check_rays=100, ratio_settings=2),
    "primitives": dict(tessellate=40, width=12, height=9, repeats=1, min_time=0.0, check_rays=150,
                       quality=False),
    "claims": dict(tessellate=30, width=12, height=9, probe_rays=500, repeats=1, min_time=0.0,
                   res_size=(8, 6), res_repeats=2, res_min_time=0.0, depths=[1, 3], n_spheres=[8, 50],
                   literal_max_depth=4, kind_size=(8, 6)),
    "tradeoffs": dict(tessellate=30, ray_size=(10, 8), repeats=1, min_time=0.0, check_rays=100,
                      brute_rays=100, max_objects=[2, 8], max_depths=[3, 6], stop_max_objects=[8],
                      render_size=(10, 8), stop_min_time=0.0, tess_levels=[20, 80], image_size=(16, 12),
                      image_spp=1, spp=[1, 4], spp_reference=9, depths=[1, 3], min_weights=[0.0, 0.1],
                      depth_reference=4),
}


def read_csv(path):
    with open(path, newline="") as f:
        lines = [line for line in f if not line.startswith("#")]
    return list(csv.DictReader(lines))


def section(rows, prefix):
    out = [r for r in rows if r["section"].startswith(prefix)]
    assert out, f"no rows in section {prefix!r}; sections: {sorted(set(r['section'] for r in rows))}"
    return out


def assert_header(path):
    """Every results file starts with the title and the command, commit, machine, date, parameters."""
    head = path.read_text().splitlines()[:7]
    assert head[0].startswith("# "), f"{path.name}: no title line: {head[0]!r}"
    for key in ("command", "commit", "machine", "date", "parameters"):
        assert any(line.startswith(f"- {key}: ") for line in head), f"{path.name}: no '{key}' line in {head}"


def assert_positive(rows, key, where):
    for r in rows:
        v = float(r[key])
        assert math.isfinite(v) and v > 0, f"{where}: {key} = {r[key]!r} in {r}"


def assert_checked(rows, key, where, must_be_zero=lambda r: True):
    """A 'k/n' disagreement count with n > 0 on every row; k = 0 where the scheme is exact."""
    for r in rows:
        k, n = (int(x) for x in r[key].split("/"))
        assert n > 0 and 0 <= k <= n, f"{where}: {key} = {r[key]!r}"
        if must_be_zero(r):
            assert k == 0, f"{where}: an exact scheme disagrees with brute force: {r}"


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """One folder the experiments write into in order, as `python -m experiments all` does."""
    return tmp_path_factory.mktemp("results")


def test_runner_lists_every_experiment_with_the_index_last():
    for name in ("speedup", "graph1", "quadrant_planes", "octree_strength", "cost_model", "primitives", "claims",
                 "tradeoffs", "validation", "index"):
        assert name in EXPERIMENTS, f"{name} is not registered in experiments/__main__.py"
    assert list(EXPERIMENTS)[-1] == "index"
    assert list(EXPERIMENTS).index("validation") == len(EXPERIMENTS) - 2
    # primitives cites the 54x that octree_strength measured.
    assert list(EXPERIMENTS).index("octree_strength") < list(EXPERIMENTS).index("primitives")


def test_unknown_parameter_is_an_error_naming_the_valid_ones():
    with pytest.raises(ValueError, match="unknown parameter.*valid: tessellate"):
        speedup.run(True, "/nonexistent", no_such_parameter=1)


def test_speedup(results):
    speedup.run(True, results, **TINY["speedup"])
    assert_header(results / "speedup.md")
    rows = read_csv(results / "speedup.csv")
    table = section(rows, "Schemes")
    for col in ("scheme", "primitives", "build_s", "primary", "shadow", "reflected", "refracted",
                "prims_tested_per_ray", "cells_visited_per_ray", "render_s", "speedup",
                "hit_disagreements", "wrong_pixels"):
        assert col in table[0], f"speedup.csv lacks column {col}"
    assert [r["scheme"] for r in table][0] == "brute"
    assert {r["accel"] for r in table} == set(tr.accelerators())   # every registered one
    assert_positive(table, "render_s", "speedup")
    assert_positive(table, "speedup", "speedup")
    assert float(table[0]["speedup"]) == 1.0
    exact = lambda r: r["stop_rule"] != "paper"          # noqa: E731
    assert_checked(table, "hit_disagreements", "speedup", exact)
    assert all(int(r["wrong_pixels"]) == 0 for r in table if exact(r)), table
    assert all(int(r["primary"]) == 12 * 9 for r in table)
    scale = section(rows, "Scaling")
    assert len({r["primitives"] for r in scale}) == 2
    assert_positive(scale, "us_per_ray", "speedup scaling")
    assert_checked(scale, "hit_disagreements", "speedup scaling")
    for png in ("speedup.png", "speedup_scaling.png"):
        assert (results / png).stat().st_size > 1000
    assert common.HEADLINE in (results / "speedup.md").read_text()


def test_octree_strength(results):
    octree_strength.run(True, results, **TINY["octree_strength"])
    assert_header(results / "octree_strength.md")
    rows = read_csv(results / "octree_strength.csv")
    sweep = section(rows, "Octree settings")
    assert {(r["scene"], r["max_objects"] if r["max_objects"] in ("1", "8") else "N", r["max_depth"])
            for r in sweep} == {(s, m, d) for s in octree_strength.SCENES for m in ("1", "8", "N")
                                for d in ("1", "3", "10")}
    assert_positive(sweep, "speedup_time", "octree_strength")
    assert_positive(sweep, "speedup_tests", "octree_strength")
    assert_checked(sweep, "hit_disagreements", "octree_strength")
    assert all(int(r["wrong_pixels"]) == 0 for r in sweep)
    for r in sweep:
        assert float(r["speedup_lo"]) <= float(r["speedup_time"]) <= float(r["speedup_hi"]), r
        # max_objects = N: one leaf, every primitive tested by every ray that enters it.
        if r["max_objects"] == r["primitives"]:
            assert int(r["leaves"]) == 1 and float(r["speedup_tests"]) < 1.5, r
        assert r["near_4_5x"] == ", ".join(k for k in ("time", "tests")
                                           if octree_strength.near(float(r[f"speedup_{k}"]))), r
    ratio = section(rows, "The section-3 ratio")
    marked = {(r["max_objects"], r["max_depth"]) for r in sweep if r["near_4_5x"]}
    weak = [r for r in ratio if r["setting"].startswith("near 4.5x")]
    assert 0 < len(weak) <= 2 and {(r["max_objects"], r["max_depth"]) for r in weak} <= marked
    assert (ratio[-1]["setting"], ratio[-1]["max_objects"], ratio[-1]["max_depth"]) == ("the defaults", "8", "10")
    assert_positive(ratio, "ratio_time", "octree_strength ratio")
    assert_positive(ratio, "ratio_tests", "octree_strength ratio")
    assert all(int(r["wrong_pixels_octree"]) == 0 for r in ratio)
    assert (results / "octree_strength.png").stat().st_size > 1000
    assert (results / "octree_strength_ratio.png").stat().st_size > 1000


def test_octree_strength_picks_the_settings_closest_to_the_paper():
    rows = [dict(max_objects=m, max_depth=d, speedup_time=t, speedup_tests=k)
            for m, d, t, k in ((1, 10, 30.0, 90.0), (256, 10, 5.0, 9.0), (8, 2, 3.0, 4.4), (64, 1, 9.0, 20.0))]
    assert octree_strength.pick_settings(rows, 5) == [(8, 2), (256, 10)]
    assert octree_strength.pick_settings(rows, 1) == [(8, 2)]


def test_quadrant_planes(tmp_path):
    quadrant_planes.run(True, tmp_path, tessellate=30, width=12, height=9, repeats=2, min_time=0.0, check_rays=100)
    assert_header(tmp_path / "quadrant_planes.md")
    rows = section(read_csv(tmp_path / "quadrant_planes.csv"), "Speedup over brute force by projection plane")
    assert [(r["scene"], r["plane"]) for r in rows] == [(s, p) for s in quadrant_planes.SCENES
                                                         for p in quadrant_planes.PLANES]
    # Exact on every plane; the rule picks one plane per scene, the one facing the camera.
    assert_checked(rows, "hit_disagreements", "quadrant_planes")
    assert all(int(r["wrong_pixels"]) == 0 for r in rows)
    assert [r["plane"] for r in rows if r["rule"] == "yes"] == ["zx", "xy"]
    assert_positive(rows, "speedup_tests", "quadrant_planes")
    assert_positive(rows, "speedup_time", "quadrant_planes")
    # plane="screen": every camera ray stays in one wedge.
    assert all(float(r["primary_cells_per_ray"]) <= 1 for r in rows if r["plane"] == "screen")
    assert any(float(r["primary_cells_per_ray"]) > 1 for r in rows if r["plane"] != "screen")
    assert (tmp_path / "quadrant_planes.png").stat().st_size > 1000


def test_graph1(tmp_path):
    graph1.run(True, tmp_path, levels=[20, 60], brute_s=0.0, max_width=16, repeats=2, min_time=0.0, check_rays=50)
    assert_header(tmp_path / "graph1.md")
    rows = section(read_csv(tmp_path / "graph1.csv"), "Speedup over brute force")
    assert {(r["scene"], r["per_shape"], r["accel"]) for r in rows} == {
        (s, n, a) for s in graph1.SCENES for n in ("20", "60") for a in ("quadrant", "octree")}
    assert_positive(rows, "speedup_time", "graph1")
    assert_positive(rows, "speedup_tests", "graph1")
    assert_checked(rows, "hit_disagreements", "graph1")
    assert all(int(r["wrong_pixels"]) == 0 for r in rows)
    assert [r["plane"] for r in rows if r["accel"] == "quadrant"] == ["zx", "zx", "xy", "xy"]
    # The octree's advantage in tests grows with the polygons (a deterministic count).
    for s in graph1.SCENES:
        octs = sorted((r for r in rows if r["scene"] == s and r["accel"] == "octree"), key=lambda r: int(r["primitives"]))
        assert float(octs[0]["speedup_tests"]) < float(octs[-1]["speedup_tests"]), octs
    assert (tmp_path / "graph1.png").stat().st_size > 1000


COST_SCENES = ["paper scene, 50 triangles a shape", "30 spheres", "100 spheres", "300 spheres", "20 superellipsoids"]


def test_cost_model(tmp_path):
    cost_model.run(True, tmp_path, scenes=COST_SCENES, sizes=[(8, 6), (12, 9), (16, 12)], repeats=2, min_time=0.0,
                   check_rays=50)
    assert_header(tmp_path / "cost_model.md")
    rows = read_csv(tmp_path / "cost_model.csv")
    models = section(rows, "Models")
    assert [r["accel"] for r in models] == list(cost_model.ACCELS)
    # Held out: the one sphere scene between two fitted ones, at all three sizes.
    assert all(int(r["held_out_rows"]) == 3 and int(r["fit_rows"]) == 12 for r in models)
    # The camera ray and the shading are the same code: no accelerator's ray is cheaper.
    assert all(float(r["a_ns_per_ray"]) >= float(models[0]["a_ns_per_ray"]) * (1 - 1e-3) for r in models), models
    renders = section(rows, "Renders")
    assert len(renders) == len(COST_SCENES) * 3 * len(cost_model.ACCELS)
    assert {r["scene"] for r in renders if r["held_out"] == "yes"} == {"100 spheres"}
    assert_positive(renders, "render_s", "cost_model")
    assert_checked(renders, "hit_disagreements", "cost_model")
    for r in renders:
        assert float(r["render_min_s"]) <= float(r["render_s"]) <= float(r["render_max_s"]), r
    sp = section(rows, "Speedups")
    assert {r["accel"] for r in sp} == set(cost_model.ACCELS) - {"brute"}
    assert_positive(sp, "speedup_tests", "cost_model")
    for r in sp:
        assert float(r["speedup_time_lo"]) <= float(r["speedup_time"]) <= float(r["speedup_time_hi"]), r
    parts = section(rows, "Time breakdown")
    assert len(parts) == len(COST_SCENES) * len(cost_model.ACCELS) and {r["size"] for r in parts} == {"16x12"}
    for r in parts:
        assert sum(float(r[f"{k}_share"]) for k in ("fixed", "rays", "tests", "nodes")) == pytest.approx(1, abs=3e-3), r
    assert (tmp_path / "cost_model.png").stat().st_size > 1000
    assert (tmp_path / "cost_model_breakdown.png").stat().st_size > 1000


def test_cost_model_rejects_unknown_scenes(tmp_path):
    with pytest.raises(ValueError, match="scenes: unknown scene.*'no such scene'"):
        cost_model.run(True, tmp_path, scenes=["30 spheres", "no such scene"])


def _synthetic_rows(rng, d=200e-6, quiet=1.0, loaded=1.6):
    """Renders whose quietest round follows the model exactly (a fixed cost d, 500 ns a ray under
    brute force and 700 ns under the others, 5 ns a node, a cost per test of each kind) and whose
    median is slowed by load: four scenes of each kind at three sizes."""
    rows = []
    for accel in cost_model.ACCELS:
        for kind, b in zip(cost_model.KINDS, (20e-9, 40e-9, 300e-9)):
            for n in (10, 30, 100, 300):
                for size in (1, 2, 3):
                    r = dict(accel=accel, kind=kind, scene=f"{n} {kind}s", primitives=n, size=f"{size}",
                             rays=int(rng.integers(1000, 9000)), tests=int(rng.integers(1000, 90000)),
                             nodes=int(rng.integers(0, 50000)))
                    t = d + b * r["tests"] + (500e-9 * r["rays"] if accel == "brute" else
                                              700e-9 * r["rays"] + 5e-9 * r["nodes"])
                    r.update(render_min_s=quiet * t, render_s=loaded * t, render_max_s=2 * loaded * t)
                    rows.append(r)
    return rows


def test_cost_model_fit_recovers_known_costs():
    # The fit reads the quietest round (render_min_s), not the loaded median, finds the costs
    # and predicts the held-out scenes without error.
    rows = _synthetic_rows(np.random.default_rng(3))
    models = cost_model.fit(rows)
    # Of four scenes a kind, the 2nd is held out (the 4th is the last: never).
    assert {r["scene"] for r in rows if r["held_out"]} == {f"30 {k}s" for k in cost_model.KINDS}
    for accel, m in models.items():
        assert m["held_out_rows"] == 3 * 3 and m["fit_rows"] == 3 * 3 * 3, m
        assert m["b_ns_per_superellipsoid_test"] == pytest.approx(300, rel=1e-6), m
        assert m["a_ns_per_ray"] == pytest.approx(500 if accel == "brute" else 700, rel=1e-6), m
        assert m["d_us_per_render"] == pytest.approx(200, rel=1e-6), m
        assert m["held_out_error_max"] < 1e-9, m


def test_cost_model_scalar_tests_cost_at_least_brute_force():
    # Renders whose tests cost the octree and the BVH nothing: the octree tests through brute
    # force's prim_intersect, so its b_kind stays at brute force's; the BVH's may go lower.
    rows = _synthetic_rows(np.random.default_rng(4))
    for r in rows:
        if r["accel"] in ("octree", "bvh"):
            r["render_min_s"] = 200e-6 + 700e-9 * r["rays"] + 5e-9 * r["nodes"]
    models = cost_model.fit(rows)
    assert "octree" in cost_model.SCALAR_TESTS and "bvh" not in cost_model.SCALAR_TESTS
    for k in cost_model.KINDS:
        assert models["octree"][f"b_ns_per_{k}_test"] == pytest.approx(models["brute"][f"b_ns_per_{k}_test"])
        assert models["bvh"][f"b_ns_per_{k}_test"] < 0.5 * models["brute"][f"b_ns_per_{k}_test"]


def test_cost_model_lower_bounds_hold():
    # Times that want a cost per ray of 0.2 get brute force's 0.5 as the floor; a column no row
    # uses keeps its bound; without a bound the exact costs come back.
    X = np.array([[1, 1, 0], [1, 2, 0], [1, 3, 0]], float)
    t = X @ np.array([1.0, 0.2, 0.0])
    assert cost_model._nnls_relative(X, t, [0, 0, 0]) == pytest.approx([1.0, 0.2, 0.0])
    beta = cost_model._nnls_relative(X, t, [0, 0.5, 0.25])
    assert beta[1] == 0.5 and beta[2] == 0.25 and beta[0] >= 0


def test_cost_model_held_out_scenes():
    rows = [dict(kind=k, scene=f"{n} {k}", primitives=n) for k in cost_model.KINDS for n in (5, 50, 500, 5000, 50000)]
    rows += [dict(kind="sphere", scene="only one", primitives=7)]
    held = cost_model.held_out_scenes([r for r in rows if r["kind"] != "sphere"] +
                                      [r for r in rows if r["scene"] in ("only one",)])
    assert held == {"50 triangle", "5000 triangle", "50 superellipsoid", "5000 superellipsoid"}


def test_primitives(results):
    primitives.run(True, results, **TINY["primitives"])
    assert_header(results / "primitives.md")
    rows = read_csv(results / "primitives.csv")
    table = section(rows, "Render time")
    assert {(r["primitive"], r["accel"]) for r in table} >= {("analytic", "brute"), ("polygons", "octree"),
                                                               ("polygons", "brute"), ("analytic", "bvh")}
    assert_positive(table, "render_s", "primitives")
    assert_positive(table, "time_over_brute_analytic", "primitives")
    assert_checked(table, "hit_disagreements", "primitives")
    assert all(int(r["wrong_pixels_vs_brute"]) == 0 for r in table)
    ratios = section(rows, "The paper's comparison")
    assert_positive(ratios, "ours", "primitives ratios")
    assert float(ratios[0]["paper"]) == pytest.approx(3800 / 70, rel=1e-3)
    # It cites the 54x octree_strength measured (run just before, into the same folder).
    weak = section(rows, "The paper's comparison")
    measured = [r for r in weak if "measured with an octree as weak" in r["comparison"]]
    strength = section(read_csv(results / "octree_strength.csv"), "The section-3 ratio")
    assert len(measured) == 1 and float(measured[0]["ours"]) == pytest.approx(float(strength[0]["ratio_time"]),
                                                                               rel=1e-2)
    assert strength[0]["setting"].startswith("near 4.5x")
    assert "measured with an octree as weak as the paper's" in (results / "primitives.md").read_text()


@pytest.mark.reference
@pytest.mark.slow
def test_primitives_image_quality(tmp_path):
    pytest.importorskip("mitsuba")
    pytest.importorskip("colour")
    primitives.run(True, tmp_path, **dict(TINY["primitives"], quality=True, quality_size=(24, 18),
                                          quality_spp=1, sweep=[20, 80], sweep_repeats=1))
    rows = read_csv(tmp_path / "primitives.csv")
    q = section(rows, "Image quality")
    analytic = next(r for r in q if r["image"] == "tracer, analytic")
    flat = next(r for r in q if r["image"].startswith("tracer") and r["image"].endswith("flat"))
    # The analytic render matches Mitsuba's analytic render far better than the polygons do.
    assert float(analytic["de2000_mean"]) < float(flat["de2000_mean"])
    sweep = section(rows, "Polygons per sphere")
    assert_positive(sweep, "render_s", "primitives sweep")
    assert_checked(sweep, "hit_disagreements", "primitives sweep")
    for png in ("primitives_faceting.png", "primitives_sweep.png"):
        assert (tmp_path / png).exists()


def test_claims(results):
    # Reads the speedup and primitives tables written above (and runs quadrant_table itself).
    claims.run(True, results, **TINY["claims"])
    assert_header(results / "claims.md")
    rows = read_csv(results / "claims.csv")
    table = section(rows, "Claims")
    for col in ("paper_section", "paper_says", "measured", "verdict", "source"):
        assert col in table[0]
    assert len(table) >= 10
    for r in table:
        assert r["verdict"].startswith(("holds", "does not hold", "not distinguishable",
                                        "not measured long enough")), r
    said = " ".join(r["paper_says"] for r in table)
    depth = next(r for r in table if "depth of the ray tree" in r["paper_says"])
    assert "mirror box" in depth["measured"] and "six spheres" in depth["measured"], depth
    for words in ("1.5x", "4.5x", "54x", "three octants", "fewer objects", "proportional to the number",
                  "need not be tested", "decision table", "faster than their tessellation (superellipsoids)",
                  "costs about as much as one with a polygon"):
        assert words in said, f"no claim row for {words!r}"
    octs = section(rows, "Octants per ray")
    counts = [sum(int(r[f"siblings_{k}"]) for k in range(5)) for r in octs]
    assert all(c == int(r["rays"]) for c, r in zip(counts, octs))
    assert (results / "claims_octants.png").exists()


def test_depth_claim_grows_with_the_levels_in_the_mirror_box_only():
    # Deterministic counts: in the closed box of mirrors nearly every ray reflects until
    # max_depth, so the tests grow about as the tree's levels; on the six spheres most rays end
    # at diffuse surfaces after one bounce.
    cfg = dict(TINY["claims"], res_size=(24, 18), depths=[1, 3, 8])
    got = {s: claims.depth_growth(cfg, s) for s in claims.DEPTH_SCENES}
    box, six = got["mirror box, polygons"], got["six spheres, polygons"]
    assert box["tests_exponent"] > 0.8 and six["tests_exponent"] < 0.5, (box, six)
    assert all(box["rays"][a] < box["rays"][b] for a, b in ((1, 3), (3, 8)))
    assert box["time"]["lo"] <= box["time"]["median"] <= box["time"]["hi"]


def test_literal_octree_counts_children_as_full_as_their_parent():
    # Nine copies of a tiny triangle in one corner and one triangle in the opposite corner: the
    # root's split separates them, and then every split hands all nine to the corner child, so
    # the paper's "each child holds fewer" fails at each split below the root until max_depth.
    import tracer as tr
    s = tr.Scene()
    tri = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.01, 0.01]])
    for _ in range(9):
        s.add_mesh(tri, [[0, 1, 2]])
    s.add_mesh(tri + 1.0, [[0, 1, 2]])
    got = claims.literal_octree(s, max_objects=8, max_depth=5)
    assert got["splits"] == 5 and got["splits_with_a_child_as_full"] == 4 and got["zooms"] == 4, got


def test_tradeoffs(results):
    tradeoffs.run(True, results, **TINY["tradeoffs"])
    assert_header(results / "tradeoffs.md")
    rows = read_csv(results / "tradeoffs.csv")
    octs = section(rows, "Octree max_objects")
    assert len(octs) == 4
    assert_positive(octs, "us_per_ray", "tradeoffs octree")
    assert_positive(octs, "memory_KB", "tradeoffs octree")
    assert_checked(octs, "hit_disagreements", "tradeoffs octree")
    assert any(r["pareto_time"] == "yes" for r in octs) and any(r["pareto_tests"] == "yes" for r in octs)
    stops = section(rows, "Stop rule")
    assert_positive(stops, "exact_s", "tradeoffs stop rule")
    assert all(int(r["exact_wrong_rays"]) == 0 for r in stops), stops
    assert {r["time_verdict"] for r in stops} <= {"saves time", "costs time", "not distinguishable",
                                                  "not measured long enough"}
    assert all(float(r["time_saved_lo"]) <= float(r["time_saved_pct"]) <= float(r["time_saved_hi"]) for r in stops)
    assert all(r["plane"] == "zx" for r in stops if r["accel"] == "quadrant" and r["scene"].startswith("paper"))
    for name in ("Tessellation level", "Samples per pixel", "Depth of the ray tree"):
        part = section(rows, name)
        assert_positive(part, "render_s", f"tradeoffs {name}")
        assert_checked(part, "hit_disagreements", f"tradeoffs {name}")
        cost = "pareto_tests" if name == "Tessellation level" else "pareto_rays"
        assert any(r["pareto_time"] == "yes" for r in part) and any(r[cost] == "yes" for r in part)
        assert_positive(part, "rays", f"tradeoffs {name}")
        assert_positive(part, "prims_tested_per_ray", f"tradeoffs {name}")
    if any(r["section"].startswith("float32 against float64: queries") for r in rows):
        prec = section(rows, "float32 against float64: queries")
        assert {r["precision"] for r in prec} == {"float32", "float64"}
        assert_positive(prec, "us_per_ray", "tradeoffs precision")
        assert all(int(r["vs_float64_hit_miss"]) == 0 for r in prec if r["precision"] == "float64")
    assert_positive(stops, "exact_tests_per_ray", "tradeoffs stop rule")
    assert all(r["pareto_tests"] in ("", "exact", "paper", "exact paper") for r in stops)
    for png in ("tradeoffs_octree.png", "tradeoffs_stop_rule.png", "tradeoffs_images.png",
                "tradeoffs_stop_rule_tests.png", "tradeoffs_images_cost.png"):
        assert (results / png).exists()


def test_index_lists_every_table_with_its_headline(results):
    index.run(True, results)
    text = (results / "README.md").read_text()
    assert_header(results / "README.md")
    for name in ("speedup", "primitives", "claims", "tradeoffs"):
        line = next((ln for ln in text.splitlines() if ln.startswith(f"- [{name}.md]")), None)
        assert line is not None, f"README.md has no line for {name}"
        assert "no headline number" not in line, line


def test_pareto_mask():
    x = [1, 2, 3, 2, 0.5]
    y = [3, 2, 1, 3, 5]
    np.testing.assert_array_equal(common.pareto_mask(x, y), [True, True, True, False, True])


def test_speedup_verdicts():
    assert claims.speedup_verdict(1.6, 1.5) == "holds"
    assert claims.speedup_verdict(20.0, 4.5).startswith("holds only as a lower bound")
    assert claims.speedup_verdict(0.8, 1.5) == "does not hold"
    assert claims.speedup_verdict(2.0, 54.3).startswith("does not hold")
    # The rounds' spread decides whether the timing can give a verdict at all.
    assert claims.speedup_verdict(1.6, 1.5, lo=1.2, hi=1.9) == "holds"
    assert claims.speedup_verdict(1.6, 1.5, lo=0.9, hi=1.9).startswith("not distinguishable")
    assert claims.speedup_verdict(6.5, 4.5, lo=6.0, hi=7.0).startswith("not distinguishable")
    assert claims.speedup_verdict(1.6, 1.5, lo=1.2, hi=1.9, sample_s=0.05).startswith("not measured long enough")


def test_time_ratio_side_has_a_band_of_about_the_same():
    assert claims.ratio_side(2.0, 1.6, 2.5) == "above"
    assert claims.ratio_side(0.4, 0.3, 0.5) == "below"
    # A median within 25 % of 1 is "about the same" whatever its spread: a ratio near 1 does
    # not flip between "faster" and "not distinguishable" from run to run.
    assert claims.ratio_side(1.16, 1.02, 1.42) == claims.ratio_side(0.9, 0.5, 1.05) == "same"
    assert claims.ratio_side(1.32, 0.99, 1.64) == "nd"


def test_claims_verdicts_are_the_same_in_two_runs(tmp_path):
    # Everything claims reads, run twice from scratch at a small size: the verdict column must not
    # change (timings too short or too noisy to decide say so, the same way each time). The
    # numbers a verdict quotes after its colon are measurements, and may differ.
    verdicts = []
    for run in ("first", "second"):
        out = tmp_path / run
        speedup.run(True, out, **TINY["speedup"])
        primitives.run(True, out, **TINY["primitives"])
        claims.run(True, out, **TINY["claims"])
        verdicts.append([(r["paper_says"], claims.verdict_class(r["verdict"]))
                         for r in section(read_csv(out / "claims.csv"), "Claims")])
    assert verdicts[0] == verdicts[1]


# ---- every registered accelerator ---------------------------------------------------------------
def test_configurations_cover_the_registry_with_the_special_sweeps(monkeypatch):
    got = common.configurations()
    assert got[0] == ("brute", {})
    assert {a for a, _ in got} == set(tr.accelerators())
    assert ("octree", {"stop_rule": "paper", "traversal": "parametric"}) in got
    assert len([a for a, _ in got if a == "quadrant"]) == 2
    fixed = common.configurations(fixed={"stop_rule": "exact"})
    assert all(p.get("stop_rule", "exact") == "exact" for _, p in fixed)
    assert len([a for a, _ in fixed if a == "octree"]) == 2
    # A newly registered accelerator appears at its defaults, with no entry in SPECIAL.
    names, params = tr.accelerators(), tr.accelerator_params
    monkeypatch.setattr(tr, "accelerators", lambda: names + ["new_accel"])
    monkeypatch.setattr(tr, "accelerator_params", lambda a: {"depth": {}} if a == "new_accel" else params(a))
    assert common.configurations()[-1] == ("new_accel", {})


def test_bench_core_has_a_row_per_accelerator_and_precision(tmp_path):
    bench_core.run(True, tmp_path, side=12, n_random=100, repeats=2, min_time=0.0, n_brute=10,
                   mesh_sizes=(300, 1000), mesh_rays=100, mesh_repeats=1, render_size=(16, 12), render_min_time=0.0)
    rows = read_csv(tmp_path / "bench_core.csv")
    rates = section(rows, "Rays per second")
    want = {(k, a, p) for k in ("coherent", "random") for a in tr.accelerators() for p in ("float32", "float64")}
    assert want <= {(r["rays"], r["accel"], r["precision"]) for r in rates}
    # The BVH: a row per instruction set this CPU supports.
    assert {r["isa"] for r in rates if r["accel"] == "bvh"} == set(tr._core.isas())
    # The mesh set: every mesh at both sizes, the BVH on every set and Embree (if installed),
    # both queries and ray sets; a build row per engine; a growth exponent per mesh.
    mesh = section(rows, "Mesh set: rays per second")
    assert_positive(mesh, "Mrays_s", "bench_core mesh set")
    engines = {("bvh", i, "float32") for i in tr._core.isas()} | {("bvh", tr._core.isas()[-1], "float64")}
    for m in bench_core.MESHES:
        got = [r for r in mesh if r["mesh"] == m]
        assert len({r["triangles"] for r in got}) == 2, m
        assert engines <= {(r["engine"], r["isa"], r["precision"]) for r in got}, m
        assert {(r["rays"], r["query"]) for r in got} == {(k, q) for k in ("coherent", "random") for q in ("closest", "any")}
    assert {r["mesh"] for r in section(rows, "Mesh set: growth")} == set(bench_core.MESHES)
    if sys.platform.startswith("linux"):
        memory = section(rows, "Mesh set: memory")
        assert {(r["mesh"], r["engine"], r["precision"]) for r in memory if r["engine"] == "bvh"} == {
            (m, "bvh", p) for m in bench_core.MESHES for p in ("float32", "float64")}
        # At 1,000 triangles the growth may stay within pages the process already has: >= 0.
        assert all(math.isfinite(float(r["rss_kept_B_per_tri"])) and float(r["rss_kept_B_per_tri"]) >= 0
                   for r in memory), memory
    assert (tmp_path / "bench_core_meshes.png").stat().st_size > 0
    assert_positive(rates, "Mrays_s", "bench_core")
    # Every rate with its spread over the rounds; the headline's rows from samples >= 0.2 s.
    for r in rates + mesh:
        assert float(r["Mrays_s_lo"]) <= float(r["Mrays_s"]) <= float(r["Mrays_s_hi"]), r
    head = [r for r in rates if (r["accel"], r["isa"], r["precision"]) in (("bvh", tr._core.isas()[-1], "float32"),
                                                                          ("embree", "", "float32"))]
    assert head and all(float(r["sample_s"]) >= common.MIN_SAMPLE_S for r in head), head
    assert_checked([r for r in rates if r["accel"] != "embree"], "disagreements_vs_brute", "bench_core")
    assert all(int(r["rays_timed"]) == 10 for r in rates if r["accel"] in ("brute", "quadrant"))
    builds = section(rows, "Build")
    assert {(r["accel"], r["precision"]) for r in builds} == {(a, p) for _, a, p in want}
    # The render against the raw queries on its own ray mix: a row per scene, the counts of its
    # ray types adding up to its rays, the ratio within its rounds' spread.
    render = section(rows, "Render against raw queries")
    assert {r["scene"] for r in render} == set(bench_core.RENDER_SCENES)
    for r in render:
        assert int(r["rays"]) == sum(int(r[f"{k}_rays"]) for k in ("primary", "shadow", "reflected")) > 0, r
        assert float(r["render_over_raw_lo"]) <= float(r["render_over_raw"]) <= float(r["render_over_raw_hi"]), r
        assert float(r["render_Mrays_s"]) > 0 and float(r["raw_Mrays_s"]) > 0, r
    assert common.HEADLINE in (tmp_path / "bench_core.md").read_text()


# ---- on a LocalCluster ---------------------------------------------------------------------------
DETERMINISTIC = {"Schemes": ["scheme", "accel", "primitives", "nodes", "leaves", "memory_KB", "primary",
                             "shadow", "reflected", "refracted", "prims_tested_per_ray",
                             "cells_visited_per_ray", "nodes_visited_per_ray", "hit_disagreements",
                             "wrong_pixels"],
                 "Scaling": ["primitives", "scheme", "rays", "rays_timed", "hit_disagreements"]}


def test_speedup_on_a_cluster_equals_in_process(tmp_path, cluster):
    speedup.run(True, tmp_path / "local", **TINY["speedup"])
    speedup.run(True, tmp_path / "remote", ex=cluster, **TINY["speedup"])
    local, remote = (read_csv(tmp_path / d / "speedup.csv") for d in ("local", "remote"))
    for part, cols in DETERMINISTIC.items():
        a, b = section(local, part), section(remote, part)
        assert [[r[c] for c in cols] for r in b] == [[r[c] for c in cols] for r in a], part
        assert all(r["host"] for r in b)


def _experiments(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "experiments", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))


def test_cli_bad_workers_or_scheduler_exit_2(tmp_path):
    run = _experiments("index", "--out", str(tmp_path), "--workers", "0")
    assert run.returncode == 2 and "positive integer" in run.stderr and "Traceback" not in run.stderr
    pytest.importorskip("distributed")
    run = _experiments("index", "--out", str(tmp_path), "--scheduler", "nohost")
    assert run.returncode == 2 and "scheduler" in run.stderr and "Traceback" not in run.stderr


def test_the_in_process_path_imports_no_dask(tmp_path):
    code = ("import sys; from experiments.__main__ import main; from experiments import speedup; "
            f"speedup.run(True, {str(tmp_path)!r}, **{TINY['speedup']!r}); "
            f"main(['index', '--out', {str(tmp_path)!r}]); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip().splitlines()[-1] == "[]"

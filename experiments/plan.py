"""`tracer plan` on every shipped scene (experiments/scenes/*.toml) at CIEDE2000-mean targets
0.5, 1 and 2: the configuration chosen, its speedup over the all-analytic float64 full-depth
reference, the verified error beside the predicted one, the planner's own cost, and how often a
verified error missed its target.

    python -m experiments plan [--quick]

Writes results/plan.md and .csv, and results/plan/NAME.png (each scene's front at target 1).
"""
from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import tracer as tr
from tracer.plan import describe, plot_front
from tracer.sceneio import load_scene

from .common import RESULTS, SCENES, TIMING_THREADS, config, write_results

NAME = "plan"
QUICK = dict(scale=0.4, targets=[1.0], budget_s=60.0)
FULL = dict(scale=1.0, targets=[0.5, 1.0, 2.0], budget_s=120.0)


def run(quick: bool = False, out_dir: Path = RESULTS, **overrides) -> Path:
    cfg = config(quick, QUICK, FULL, overrides)
    out_dir = Path(out_dir)
    (out_dir / NAME).mkdir(parents=True, exist_ok=True)
    rows = []
    for path in sorted(SCENES.glob("*.toml")):
        scene, camera, st = load_scene(path)
        w = max(16, round(st["width"] * cfg["scale"]))
        h = max(12, round(st["height"] * cfg["scale"]))
        free_spp = "spp" not in tomllib.loads(path.read_text()).get("render", {})
        for target in cfg["targets"]:
            p = tr.plan(scene, camera, w, h, max_error=target, metric="de2000_mean",
                        budget_s=cfg["budget_s"], spp=None if free_spp else st["spp"],
                        max_depth=st["max_depth"], threads=TIMING_THREADS)
            if target == 1.0:
                plot_front(p, out_dir / NAME / f"{path.stem}.png")
            r = p.renders
            rows.append(dict(
                scene=path.stem, size=f"{w}x{h}", target=target,
                chosen=describe(p.config, p.reference),
                predicted_error=p.predicted_error, verified_error=p.measured_error,
                met="yes" if p.met else "NO", reference_s=p.reference_time,
                planned_s=p.measured_time, speedup=p.speedup,
                predicted_s=p.predicted_time, planner_s=r["seconds"],
                planner_cost=r["seconds"] / p.reference_time,
                renders=f"{r['full']} full + {r['proxy']} proxy + {r['probes']} probes",
                tessellated=len(p.config["shapes"]),
                analytic=sum(g.kind != "mesh" for g in scene.geometries) - len(p.config["shapes"])))
    misses = sum(r["met"] != "yes" for r in rows)
    mixed = [r for r in rows if r["tessellated"] and r["analytic"]]
    ratios = [r["verified_error"] / r["predicted_error"] for r in rows
              if r["verified_error"] is not None and r["predicted_error"] > 0]
    speedups = [r["speedup"] for r in rows if r["speedup"]]
    text = f"""
Each row is one `tr.plan(scene, camera, w, h, max_error=target, metric="de2000_mean")` (as
`tracer plan SCENE.toml --max-error TARGET` runs it; docs/plan.md). The reference is every
shape analytic, float64, the scene's max_depth with min_weight=0 (depth 0 without mirrors or
glass), at the scene's spp (16 where the file leaves spp free). `chosen` lists what differs
from it (gN:N400s: geometry N as a mesh of about 400 triangles, smooth normals; f: flat).
predicted_error is the chosen state's error on the proxy (about 80x60 pixels); verified_error
is measured at the full size against the reference render; speedup = reference_s /
planned_s, both full-size renders including the structure's build. planner_cost is the
planner's wall time in units of one reference render. Renders run on {TIMING_THREADS} thread;
times are wall seconds on a shared machine, so the choice among near-equal configurations
varies from run to run; the verified error does not depend on timing.

Targets missed after verification: {misses} of {len(rows)}. Plans that mix analytic and
tessellated shapes: {len(mixed)} ({', '.join(sorted({r['scene'] for r in mixed})) or 'none'}).
Verified / predicted error: {min(ratios):.2f} to {max(ratios):.2f} (median
{sorted(ratios)[len(ratios) // 2]:.2f}) over the {len(ratios)} plans with a non-zero prediction.
""" if ratios else "\nNo plan had a non-zero predicted error.\n"
    cols = ["scene", "size", "target", "chosen", "predicted_error", "verified_error", "met",
            "reference_s", "planned_s", "speedup", "predicted_s", "planner_s", "planner_cost",
            "renders"]
    return write_results(
        NAME, "tracer plan: the cheapest configuration within a CIEDE2000 target, verified",
        cfg, [("", rows, cols)], text=text, out_dir=out_dir,
        headline=f"{len(rows) - misses} of {len(rows)} plans met their CIEDE2000 target when "
                 f"verified at full size; speedup over the all-analytic float64 full-depth "
                 f"reference {min(speedups):.2f}x to {max(speedups):.2f}x")


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv[1:]))

"""`tracer plan` on every shipped scene (experiments/scenes/*.toml) at CIEDE2000-mean targets
0.5, 1 and 2: the configuration chosen, its speedup over the all-analytic float64 full-depth
reference, the verified error beside the predicted one, the planner's own cost, and how often a
verified error missed its target.

    python -m experiments plan [--quick]

Writes results/plan.md and .csv, and results/plan/NAME.png (each scene's front at target 1).
The full run sizes each scene (its file's aspect) so that one reference render lasts at least
min_reference_s: the planner's cost in reference renders is then not a count of fixed overheads.
"""
from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import math
import time

import tracer as tr
from tracer.plan import FREE_SPP_REFERENCE, describe, is_specular, plot_front
from tracer.sceneio import load_scene

from .common import RESULTS, SCENES, TIMING_THREADS, config, write_results

NAME = "plan"
QUICK = dict(scale=0.4, min_reference_s=0.0, targets=[1.0], budget_s=60.0)
FULL = dict(scale=1.0, min_reference_s=1.0, targets=[0.5, 1.0, 2.0], budget_s=120.0)


def plan_size(scene, camera, st, spp, cfg) -> tuple[int, int]:
    """The file's size x scale, enlarged (same aspect) until one reference render (every shape
    analytic, float64, full depth, min_weight 0) lasts at least min_reference_s."""
    w, h = max(16, round(st["width"] * cfg["scale"])), max(12, round(st["height"] * cfg["scale"]))
    depth = st["max_depth"] if is_specular(scene) else 0
    for _ in range(3):          # render time is about proportional to the pixels
        if not cfg["min_reference_s"]:
            break
        t0 = time.process_time()     # CPU seconds, as the planner times its renders
        tr.render(scene, camera, w, h, spp=spp, max_depth=depth, min_weight=0.0, accel="bvh",
                  precision="float64", threads=TIMING_THREADS, progress=False)
        seconds = time.process_time() - t0
        if seconds >= cfg["min_reference_s"]:
            break
        f = math.sqrt(1.2 * cfg["min_reference_s"] / seconds)
        w, h = round(w * f), round(h * f)
    return w, h


def run(quick: bool = False, out_dir: Path = RESULTS, **overrides) -> Path:
    cfg = config(quick, QUICK, FULL, overrides)
    out_dir = Path(out_dir)
    (out_dir / NAME).mkdir(parents=True, exist_ok=True)
    rows = []
    for path in sorted(SCENES.glob("*.toml")):
        scene, camera, st = load_scene(path)
        free_spp = "spp" not in tomllib.loads(path.read_text()).get("render", {})
        w, h = plan_size(scene, camera, st, FREE_SPP_REFERENCE if free_spp else st["spp"], cfg)
        for target in cfg["targets"]:
            p = tr.plan(scene, camera, w, h, max_error=target, metric="de2000_mean",
                        budget_s=cfg["budget_s"], spp=None if free_spp else st["spp"],
                        max_depth=st["max_depth"], threads=TIMING_THREADS)
            if target == 1.0:
                plot_front(p, out_dir / NAME / f"{path.stem}.png")
            r = p.renders
            rows.append(dict(
                scene=path.stem, size=f"{w}x{h}", proxy="x".join(map(str, p.proxy_size)),
                target=target,
                chosen=describe(p.config, p.reference),
                predicted_error=p.predicted_error, verified_error=p.measured_error,
                met="yes" if p.met else "NO", reference_s=p.reference_time,
                planned_s=p.measured_time, speedup=p.speedup,
                predicted_s=p.predicted_time, planner_s=r["seconds"],
                planner_cpu_s=r["cpu_seconds"], planner_cost=p.search_cost,
                renders=f"{r['full']} full + {r['proxy']} proxy + {r['probes']} probes",
                verified_over_predicted=(p.measured_error / p.predicted_error
                                         if p.measured_error is not None and p.predicted_error > 0
                                         else None),
                tessellated=len(p.config["shapes"]),
                analytic=sum(g.kind != "mesh" for g in scene.geometries) - len(p.config["shapes"])))
    misses = sum(r["met"] != "yes" for r in rows)
    mixed = [r for r in rows if r["tessellated"] and r["analytic"]]
    ratios = [r["verified_over_predicted"] for r in rows
              if r["verified_over_predicted"] is not None]
    costs = sorted(r["planner_cost"] for r in rows)
    secs = sorted(r["planner_cpu_s"] for r in rows)
    refs = sorted(r["reference_s"] for r in rows)
    sizes = (f"Sizes: each scene's file size x {cfg['scale']:g}" if not cfg["min_reference_s"] else
             f"Sizes: each scene enlarged from its file's (same aspect) until a reference render "
             f"lasts at least {cfg['min_reference_s']:g} s")
    speedups = [r["speedup"] for r in rows if r["speedup"]]
    text = f"""
Each row is one `tr.plan(scene, camera, w, h, max_error=target, metric="de2000_mean")` (as
`tracer plan SCENE.toml --max-error TARGET` runs it; docs/plan.md). The reference is every
shape analytic, float64, the scene's max_depth with min_weight=0 (depth 0 without mirrors or
glass), at the scene's spp (16 where the file leaves spp free). `chosen` lists what differs
from it (gN:N400s: geometry N as a mesh of about 400 triangles, smooth normals; f: flat).
predicted_error is the chosen state's error on the proxy (`proxy`: about 1/16 of the pixels,
within 40x30 to 80x60); verified_error is measured at the full size against the reference
render; speedup = reference_s / planned_s, both full-size renders including the structure's
build. Times are CPU seconds of the process (the planner times its renders so: on this shared
machine wall time also counts the other jobs). planner_cost is the planner's whole CPU time
(planner_cpu_s: references, proxies, probes, verification, revert table) in units of one
reference render (reference_s); planner_s is its wall time.
{sizes}. Renders run on {TIMING_THREADS} thread. Near-equal configurations still trade
places from run to run (millisecond proxy timings); the verified error does not depend on
timing.

Targets missed after verification: {misses} of {len(rows)}. Plans that mix analytic and
tessellated shapes: {len(mixed)} ({', '.join(sorted({r['scene'] for r in mixed})) or 'none'}).
Verified / predicted error: {min(ratios):.2f} to {max(ratios):.2f} (median
{sorted(ratios)[len(ratios) // 2]:.2f}) over the {len(ratios)} plans with a non-zero prediction.
Planner cost: {costs[0]:.1f} to {costs[-1]:.1f} reference renders (median
{costs[len(costs) // 2]:.1f}), {secs[0]:.3g} to {secs[-1]:.3g} CPU s, with reference renders of
{refs[0]:.3g} to {refs[-1]:.3g} CPU s.
""" if ratios else "\nNo plan had a non-zero predicted error.\n"
    cols = ["scene", "size", "proxy", "target", "chosen", "predicted_error", "verified_error",
            "verified_over_predicted", "met", "reference_s", "planned_s", "speedup", "predicted_s",
            "planner_cpu_s", "planner_s", "planner_cost", "renders"]
    return write_results(
        NAME, "tracer plan: the cheapest configuration within a CIEDE2000 target, verified",
        cfg, [("", rows, cols)], text=text, out_dir=out_dir,
        headline=f"{len(rows) - misses} of {len(rows)} plans met their CIEDE2000 target when "
                 f"verified at full size; speedup over the all-analytic float64 full-depth "
                 f"reference {min(speedups):.2f}x to {max(speedups):.2f}x; the search cost "
                 f"{min(r['planner_cost'] for r in rows):.1f} to "
                 f"{max(r['planner_cost'] for r in rows):.1f} reference renders")


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv[1:]))

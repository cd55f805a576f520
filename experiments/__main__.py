"""python -m experiments [all|NAME ...] [--quick] [--out DIR] [--workers N | --scheduler ADDR]

Regenerates results/: each experiment writes results/NAME.md and .csv (and plots). `all` runs
every experiment in order; Ctrl-C stops after the current one finishes writing nothing partial,
and keeps what the finished ones wrote. The experiments that sweep configurations (speedup,
graph1, quadrant_planes, octree_strength, cost_model, claims, tradeoffs, bench_core,
validation) run them as tasks: in this process by default (no Dask needed), on a Dask
LocalCluster of N worker processes with --workers N, or on an existing Dask cluster with
--scheduler tcp://HOST:8786 (tracer.distributed)."""
from __future__ import annotations

import argparse
import importlib
import inspect
import sys
import time
from pathlib import Path

from tracer import distributed

from .common import RESULTS

# name -> module; each module has run(quick: bool, out_dir: Path) -> None
EXPERIMENTS = {
    "gallery": "experiments.gallery",
    "quadrant_table": "experiments.quadrant_table",
    "shapes_figure": "experiments.shapes_figure",
    "shapes_convergence": "experiments.shapes_convergence",
    "shapes_render_times": "experiments.shapes_render_times",
    "speedup": "experiments.speedup",
    "graph1": "experiments.graph1",
    "quadrant_planes": "experiments.quadrant_planes",
    "octree_strength": "experiments.octree_strength",
    "cost_model": "experiments.cost_model",
    "primitives": "experiments.primitives",          # cites octree_strength's measured 54x
    "claims": "experiments.claims",
    "tradeoffs": "experiments.tradeoffs",
    "bench_core": "experiments.bench_core",
    "stability": "experiments.stability",
    "plan": "experiments.plan",
    "validation": "experiments.validation",
    "index": "experiments.index",          # results/README.md, from what the others wrote: last
}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("names", nargs="*", default=["all"], help=f"all, or some of: {', '.join(EXPERIMENTS)}")
    p.add_argument("--quick", action="store_true", help="small sizes and few repeats (minutes, not half an hour)")
    p.add_argument("--out", type=Path, default=RESULTS, help="output directory (default: results/)")
    distributed.add_options(p)
    a = p.parse_args(argv)
    names = list(EXPERIMENTS) if a.names == ["all"] else a.names
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        p.error(f"unknown experiment(s) {', '.join(unknown)}; valid: all, {', '.join(EXPERIMENTS)}")
    try:
        ex = (distributed.InProcess() if a.workers is None and a.scheduler is None
              else distributed.DaskExecutor(a.workers, a.scheduler))
    except ValueError as exc:           # a bad --scheduler address, or Dask missing
        p.exit(2, f"{p.prog}: error: {exc}\n")
    print(f"[experiments] running on: {ex.description}", flush=True)
    done = []
    t_all = time.perf_counter()
    try:
        for name in names:
            t0 = time.perf_counter()
            print(f"[experiments] {name} ({'quick' if a.quick else 'full'}) ...", flush=True)
            run = importlib.import_module(EXPERIMENTS[name]).run
            # The experiments that sweep configurations take the executor.
            kw = {"ex": ex} if "ex" in inspect.signature(run).parameters else {}
            run(quick=a.quick, out_dir=a.out, **kw)
            done.append(name)
            print(f"[experiments] {name} done in {time.perf_counter() - t0:.1f} s", flush=True)
    except KeyboardInterrupt:
        print(f"\n[experiments] interrupted during {name}; finished and kept: {', '.join(done) or 'none'}",
              file=sys.stderr)
        return 130
    finally:
        ex.close()
    print(f"[experiments] all done in {time.perf_counter() - t_all:.1f} s: {', '.join(done)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

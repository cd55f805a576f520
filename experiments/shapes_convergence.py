"""Analytic shapes against their tessellations: on a dense grid of camera rays, how often the
two disagree on hit/miss and how far apart their hits are, as the triangle count N grows; the
chord error of a mesh predicts about 1/N for both (docs/shapes.md).

    python -m experiments.shapes_convergence [--quick]

Writes results/shapes_convergence.md and .csv.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import tracer as tr

from .common import RESULTS, config, progress, write_results

NAME = "shapes_convergence"
QUICK = dict(resolution=160, counts=[100, 400, 1600, 6400])
FULL = dict(resolution=400, counts=[100, 400, 1600, 6400, 25600])

CAMERA = tr.Camera((0.6, -4.0, 2.2), (0.0, 0.0, 0.3), (0, 0, 1), 32)
SHAPES = {
    "sphere": lambda s, n: s.add_sphere((0, 0, 0.3), 1.0, tessellate=n),
    "superellipsoid e1=0.5 e2=1.5": lambda s, n: s.add_superellipsoid(
        (0, 0, 0.3), (1, 0.8, 0.7), 0.5, 1.5, rotation=((0, 0, 1), 20), tessellate=n),
    "superellipsoid e1=e2=0.3 (box-like)": lambda s, n: s.add_superellipsoid(
        (0, 0, 0.3), (1, 0.8, 0.7), 0.3, 0.3, rotation=((0, 0, 1), 20), tessellate=n),
    "superellipsoid e1=e2=2.5 (pinched)": lambda s, n: s.add_superellipsoid(
        (0, 0, 0.3), (1, 0.8, 0.7), 2.5, 2.5, rotation=((0, 0, 1), 20), tessellate=n),
    "conoid (ellipse to line)": lambda s, n: s.add_conoid(tessellate=n),
    "cylindroid (ellipse to parabola)": lambda s, n: s.add_cylindroid(tessellate=n),
}


def measure(add, counts, resolution):
    """Rows per N: hit/miss disagreement and |t_analytic - t_mesh| over rays both hit."""
    O, D = CAMERA.rays(resolution, resolution)
    O, D = O.reshape(-1, 3), D.reshape(-1, 3)
    s = tr.Scene()
    add(s, None)
    ha = s.intersect(O, D)
    rows = []
    for n in counts:
        s = tr.Scene()
        add(s, n)
        hm = s.intersect(O, D)
        a, m = np.isfinite(ha.t), np.isfinite(hm.t)
        gap = np.abs(ha.t[a & m] - hm.t[a & m])
        rows.append(dict(N=n, triangles=len(s.mesh(0)[1]), rays_hit=int(a.sum()),
                         hit_miss=float(np.mean(a != m)), gap_mean=float(gap.mean()),
                         gap_median=float(np.median(gap)), gap_p99=float(np.quantile(gap, 0.99)),
                         gap_max=float(gap.max())))
    return rows


def slope(rows, key):
    N = np.array([r["triangles"] for r in rows], float)
    y = np.array([r[key] for r in rows], float)
    ok = y > 0
    return float(np.polyfit(np.log(N[ok]), np.log(y[ok]), 1)[0]) if ok.sum() >= 2 else float("nan")


def run(quick: bool = False, out_dir: Path = RESULTS, **overrides) -> Path:
    cfg = config(quick, QUICK, FULL, overrides)
    sections, fits = [], []
    for name, add in progress(SHAPES.items(), desc=NAME, unit="shape"):
        rows = measure(add, cfg["counts"], cfg["resolution"])
        sections.append((name, rows, ["N", "triangles", "hit_miss", "gap_mean", "gap_median",
                                      "gap_p99", "gap_max"]))
        fits.append(dict(shape=name, slope_gap_mean=slope(rows, "gap_mean"),
                         slope_gap_p99=slope(rows, "gap_p99"), slope_hit_miss=slope(rows, "hit_miss")))
    text = f"""
Each shape is traced analytically and as meshes of about N triangles (`tessellate=N`), with
the same {cfg['resolution']}x{cfg['resolution']} pixel-centre camera rays (camera at
{CAMERA.origin} looking at {CAMERA.target}, fov {CAMERA.fov}), float64, BVH. `hit_miss` is the
fraction of rays that hit one and miss the other (the silhouette band; for the open patches
also their border); `gap_*` are |t_analytic - t_mesh| over rays that hit both, in scene units
(the shapes are about 2 units across). The chord error of a mesh with edges h ~ N^-1/2 is
~ h^2 ~ 1/N: the fitted slopes of log(value) against log(triangles) below should be close
to -1. The last hit_miss values are a few rays of the grid, so their slope is noisier.
"""
    sections.insert(0, ("Fitted slopes (log-log, against the triangle count)", fits,
                        ["shape", "slope_gap_mean", "slope_gap_p99", "slope_hit_miss"]))
    csv_rows = [dict(shape=h, **r) for h, rs, _ in sections[1:] for r in rs]
    mean_slope = np.mean([f["slope_gap_mean"] for f in fits])
    return write_results(NAME, "Analytic shapes against their tessellations: convergence", cfg,
                         sections, text=text, out_dir=out_dir, csv_rows=csv_rows,
                         headline=f"the hit-distance gap falls as N^{mean_slope:.2f} on average "
                                  "(chord error predicts N^-1)")


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv[1:]))

"""results/validation.md and .csv: every shipped scene and every accelerator judged by Embree
(hits) and Mitsuba 3 (image), with the tolerances of `tracer check` (reference/check.py).

    python -m experiments.validation [--quick] [--out results] [--workers N | --scheduler ADDR]

--quick: 64x48 images, 4 spp, 2048 secondary rays; otherwise each scene's own [render]
width, height and spp, and 8192 secondary rays. Both precisions. Exit status 1 when a
tolerance is broken (the files are written either way). Each scene is a task on the executor
(tracer.distributed: in this process by default).
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

from experiments.common import command, header
from tracer import distributed

ROOT = Path(__file__).resolve().parents[1]
SCENES_DIR = ROOT / "experiments" / "scenes"
NAME = "validation"
PRECISIONS = ("float64", "float32")
SEED = 0
TESSELLATE = 1000   # triangles per analytic shape where Mitsuba has no counterpart
QUICK_TEXT = "quick (64x48, 4 spp, 2048 secondary rays)"
FULL_TEXT = "each scene's [render] size and spp, 8192 secondary rays"

CSV_FIELDS = ["scene", "accel", "precision", "check", "width", "height", "spp", "max_depth",
              "rays", "hit_miss", "hit_miss_ties", "cracks", "ref_cracks", "prim", "prim_ties",
              "t_err_max", "t_rel_max", "de2000_mean", "de2000_p99", "de2000_max", "max_abs",
              "n_over", "tracer_s", "tracer_s_lo", "tracer_s_hi", "mitsuba_s", "mitsuba_warm_s",
              "mitsuba_warm_s_lo", "mitsuba_warm_s_hi", "mitsuba_over_tracer", "mitsuba_over_tracer_lo",
              "mitsuba_over_tracer_hi", "mitsuba_variant", "ok"]


def _header(title, params) -> str:
    """experiments.common.header, with the command as typed for `python -m experiments.validation`
    (common names only `python -m experiments`)."""
    text = header(title, params)
    if sys.argv and sys.argv[0].endswith("validation.py"):
        typed = " ".join(["python -m experiments.validation"] + sys.argv[1:])
        text = text.replace(f"- command: `{command()}`", f"- command: `{typed}`", 1)
    return text


def _versions() -> str:
    out = []
    for mod in ("numpy", "embreex", "mitsuba", "drjit", "colour"):
        try:
            m = __import__(mod)
            out.append(f"{'colour-science' if mod == 'colour' else mod} {m.__version__}")
        except Exception:  # noqa: BLE001 - a version line is informative only
            out.append(f"{mod} (missing)")
    return ", ".join(out)


def check_task(path, name, tessellate, images, quick, accels):
    """One scene (tessellated or not): the check of reference/check.py, as a dict."""
    from tracer.sceneio import load_scene

    from reference import check

    scene, camera, settings = load_scene(path, tessellate=tessellate)
    if quick:
        w, h, spp, rays = 64, 48, 4, 2048
    else:
        w, h, spp, rays = settings["width"], settings["height"], settings["spp"], 8192
    # repeats=0: the check renders each image once, untimed; the times come from time_images.
    result = check.check_scene(scene, camera, w, h, spp=spp, max_depth=settings["max_depth"],
                               accels=accels, precisions=PRECISIONS, n_rays=rays, seed=SEED,
                               out_dir=None, name=name, images=images, repeats=0)
    time_images(result, scene, camera, w, h, spp, settings["max_depth"])
    return result


TIMING_ROUNDS = 5


def time_images(result, scene, camera, w, h, spp, max_depth):
    """The render times of the images compared (every accelerator x precision, and Mitsuba's
    warm render): wall time (Mitsuba runs on all cores, the tracer too, as a user runs them),
    TIMING_ROUNDS interleaved rounds (common.interleaved_medians; the check's own render was
    the warm-up), each time its median and spread, and Mitsuba's over the tracer's round by
    round. Fills the image rows of the check's result in place."""
    import tracer as tr

    from experiments.common import interleaved_medians, round_ratios
    from reference import mitsuba as ref_mitsuba

    if not result["images"]:
        return
    fns = {(r["accel"], r["precision"]): (lambda a=r["accel"], p=r["precision"]: tr.render(
        scene, camera, w, h, spp=spp, max_depth=max_depth, accel=a, precision=p, progress=False))
        for r in result["images"]}
    fns["mitsuba"] = lambda: ref_mitsuba.render(scene, camera, w, h, spp=spp, max_depth=max_depth)
    times = interleaved_medians(fns, repeats=TIMING_ROUNDS, warmup=0, desc=f"validation {result['name']}",
                                clock="wall")
    m = times.spread("mitsuba", wall=True)
    for r in result["images"]:
        key = (r["accel"], r["precision"])
        t, ratio = times.spread(key, wall=True), round_ratios(times, "mitsuba", key, wall=True)
        r.update(tracer_s=t["median"], tracer_s_lo=t["lo"], tracer_s_hi=t["hi"], mitsuba_warm_s=m["median"],
                 mitsuba_warm_s_lo=m["lo"], mitsuba_warm_s_hi=m["hi"], mitsuba_over_tracer=ratio["median"],
                 mitsuba_over_tracer_lo=ratio["lo"], mitsuba_over_tracer_hi=ratio["hi"])


def validate(quick: bool, scenes=None, accels=None, ex=None):
    """Run the check for every scene, each a task on the executor `ex` (None: in this process):
    a list of (scene path, check result)."""
    import tracer as tr
    from tracer.sceneio import load_scene

    from reference import mitsuba as ref_mitsuba

    from experiments.common import run_tasks

    scenes = sorted(scenes or SCENES_DIR.glob("*.toml"))
    accels = list(accels or tr.accelerators())
    paths, tasks = [], []
    for path in scenes:
        scene, _, _ = load_scene(path)
        if ref_mitsuba.unsupported_geometries(scene):
            # Hits of the analytic scene against brute force here; the image comparison on
            # the same scene tessellated (Mitsuba has no superellipsoids, conoids, cylindroids).
            variants = [(path.stem, None, False), (f"{path.stem} (tessellate={TESSELLATE})", TESSELLATE, True)]
        else:
            variants = [(path.stem, None, True)]
        for name, tessellate, images in variants:
            paths.append(path)
            tasks.append((check_task, (path, name, tessellate, images, quick, accels)))
    return list(zip(paths, run_tasks(ex, tasks, desc="validation")))


def _rows(results):
    rows = []
    for path, r in results:
        base = dict(scene=r["name"], width=r["width"], height=r["height"], spp=r["spp"],
                    max_depth=r["max_depth"],
                    mitsuba_variant=(r.get("mitsuba") or {}).get("variant", ""))
        for hrow in r["hits"]:
            rows.append(dict(base, accel=hrow["accel"], precision=hrow["precision"],
                             check=f"hits vs {hrow['reference']} ({hrow['geometry']})",
                             **{k: hrow[k] for k in ("rays", "hit_miss", "hit_miss_ties", "cracks",
                                                     "ref_cracks", "prim", "prim_ties",
                                                     "t_err_max", "t_rel_max", "ok")}))
        for irow in r["images"]:
            from reference.check import TOLERANCES
            ok = irow["de2000_mean"] <= TOLERANCES["de2000_mean"][0] and \
                irow["de2000_p99"] <= TOLERANCES["de2000_p99"][0]
            rows.append(dict(base, accel=irow["accel"], precision=irow["precision"],
                             check="image vs mitsuba", ok=ok,
                             **{k: irow[k] for k in ("de2000_mean", "de2000_p99", "de2000_max",
                                                     "max_abs", "n_over", "tracer_s", "tracer_s_lo",
                                                     "tracer_s_hi", "mitsuba_s", "mitsuba_warm_s",
                                                     "mitsuba_warm_s_lo", "mitsuba_warm_s_hi",
                                                     "mitsuba_over_tracer", "mitsuba_over_tracer_lo",
                                                     "mitsuba_over_tracer_hi")}))
    return rows


def _fmt(x, spec):
    if x is None or x == "" or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return format(x, spec)


def write(results, out_dir, quick):
    from reference import check

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = _rows(results)
    with open(out_dir / f"{NAME}.csv", "w", newline="") as f:
        params = {"mode": QUICK_TEXT if quick else FULL_TEXT, "precisions": "/".join(PRECISIONS),
                  "seed": SEED}
        for line in _header("Validation", params).splitlines():
            if line.strip():
                f.write("# " + line.lstrip("# ") + "\n")
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
        w.writeheader()
        for row in rows:
            w.writerow({k: row.get(k, "") for k in CSV_FIELDS})
    info = next((r["mitsuba"] for _, r in results if r.get("mitsuba")), None)
    failures = [f"{p.stem}: {m}" for p, r in results for m in r["failures"]]
    params = {"mode": QUICK_TEXT if quick else FULL_TEXT, "precisions": "/".join(PRECISIONS),
              "seed": SEED, "scenes": " ".join(dict.fromkeys(p.name for p, _ in results))}
    head = _header("Validation: the tracer against Embree (hits) and Mitsuba 3 (images)", params)
    lines = head.rstrip("\n").splitlines() + [
             f"- Mitsuba: " + (f"variant **{info['variant']}** ({info['reason']}), integrator "
                               f"{info['integrator']}" if info else "not run"),
             f"- versions: {_versions()}", ""]
    lines += ["Hits: the camera rays (pixel centres) plus random secondary rays (from the hit "
              "points into the hemisphere, from inside the scene's bounds, at triangle edges and "
              "vertices), float32-rounded, through each accelerator and Embree on the scene's "
              "float32 triangles; scenes with analytic shapes also through the tracer's brute "
              "force on the whole scene. `ties` are disagreements on shared edges, open borders "
              "and silhouettes where either answer is right; `ref cracks` are rays Embree let "
              "through a closed surface. t err is the hit points' distance across the surface "
              "relative to the coordinates' size.", ""]
    hdr = ["scene", "accel", "precision", "reference", "rays", "hit/miss", "ties", "prim_id",
           "ties", "ref cracks", "t err", "ok"]
    lines += ["| " + " | ".join(hdr) + " |", "|" + "---|" * len(hdr)]
    for r in rows:
        if not r["check"].startswith("hits"):
            continue
        lines.append("| " + " | ".join(str(x) for x in [
            r["scene"], r["accel"], r["precision"], r["check"][len("hits vs "):], r["rays"],
            r["hit_miss"], r["hit_miss_ties"], r["prim"], r["prim_ties"], r["ref_cracks"],
            _fmt(r["t_err_max"], ".1e"), "ok" if r["ok"] else "**FAIL**"]) + " |")
    lines += ["", "Images: the tracer's render against Mitsuba's (same pixel-centre sample grid, "
              f"box filter). Times: wall time, the tracer and Mitsuba on all cores as a user runs them; "
              f"median (lowest..highest) of {TIMING_ROUNDS} interleaved rounds after the check's own "
              "render, every accelerator, precision and Mitsuba's warm render in turn in each round "
              "(experiments.common.interleaved_medians), the time ratio round by round; Mitsuba's "
              "first call, once (it includes JIT compilation unless drjit's kernel cache is warm), "
              "beside its warm median.", ""]
    hdr = ["scene", "size", "spp", "accel", "precision", "dE00 mean", "dE00 p99", "max abs",
           f"dE00>{1:g}", "tracer s", "mitsuba s (first / warm)", "mitsuba / tracer time", "ok"]
    lines += ["| " + " | ".join(hdr) + " |", "|" + "---|" * len(hdr)]
    for r in rows:
        if r["check"] != "image vs mitsuba":
            continue
        lines.append("| " + " | ".join(str(x) for x in [
            r["scene"], f"{r['width']}x{r['height']}", r["spp"], r["accel"], r["precision"],
            _fmt(r["de2000_mean"], ".4f"), _fmt(r["de2000_p99"], ".3f"), _fmt(r["max_abs"], ".2e"),
            r["n_over"], f"{_fmt(r['tracer_s'], '.4f')} ({_fmt(r['tracer_s_lo'], '.4f')}.."
            f"{_fmt(r['tracer_s_hi'], '.4f')})",
            f"{_fmt(r['mitsuba_s'], '.3f')} / {_fmt(r['mitsuba_warm_s'], '.3f')} "
            f"({_fmt(r['mitsuba_warm_s_lo'], '.3f')}..{_fmt(r['mitsuba_warm_s_hi'], '.3f')})",
            f"{_fmt(r['mitsuba_over_tracer'], '.2f')}x ({_fmt(r['mitsuba_over_tracer_lo'], '.2f')}.."
            f"{_fmt(r['mitsuba_over_tracer_hi'], '.2f')})",
            "ok" if r["ok"] else "**FAIL**"]) + " |")
    not_comp = [f"{p.stem}: {m}" for p, r in results for m in r["not_comparable"]]
    if not_comp:
        lines += ["", "Not comparable with Mitsuba: " + "; ".join(not_comp)]
    lines += ["", "Tolerances (the test fails beyond them):", ""]
    lines += [f"- {k} <= {v:g}: {why}" for k, (v, why) in check.TOLERANCES.items()]
    lines += ["", "Result: " + ("all tolerances hold." if not failures else
                                "**broken tolerances:**")]
    lines += [f"- {m}" for m in failures]
    (out_dir / f"{NAME}.md").write_text("\n".join(lines) + "\n")
    return failures


def run(quick: bool, out_dir, ex=None) -> None:
    """Write OUT_DIR/validation.md and .csv (the entry point of `python -m experiments all`)."""
    failures = write(validate(quick, ex=ex), out_dir, quick)
    print(f"{NAME}: {'all tolerances hold' if not failures else f'{len(failures)} broken'}"
          f" -> {Path(out_dir) / (NAME + '.md')}")
    for m in failures:
        print(f"  {m}")
    run.failures = failures


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.validation", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="small images and fewer rays")
    p.add_argument("--out", type=Path, default=ROOT / "results", help="output folder")
    distributed.add_options(p)
    args = p.parse_args(argv)
    try:
        ex = (distributed.InProcess() if args.workers is None and args.scheduler is None
              else distributed.DaskExecutor(args.workers, args.scheduler))
    except ValueError as exc:           # a bad --scheduler address, or Dask missing
        p.exit(2, f"{p.prog}: error: {exc}\n")
    try:
        run(args.quick, args.out, ex=ex)
    except KeyboardInterrupt:
        print("interrupted; nothing written", file=sys.stderr)
        return 130
    finally:
        ex.close()
    return 1 if run.failures else 0


if __name__ == "__main__":
    sys.exit(main())

"""Sweeps: a matrix of scenes x accelerators x parameters x precisions, measured cell by cell,
in this process or on a Dask cluster (tracer.distributed). The spec format is docs/sweeps.md.

    tracer sweep SWEEP.toml -o OUTDIR [--workers N | --scheduler ADDR] [--retry-errors]

    out = run_sweep("sweep.toml", "out")                  # in this process; out.rows, .computed
    with distributed.executor(workers=2) as ex:           # or scheduler="tcp://HOST:8786"
        out = run_sweep("sweep.toml", "out", ex)

writes OUTDIR/NAME.csv (one row per cell), OUTDIR/NAME.md (a table per measure) and
OUTDIR/NAME.png (a plot per measure), and keeps each finished cell in OUTDIR/NAME.cells/KEY.json,
KEY a hash of the cell's inputs (scene content, accelerator, parameters, precision, rays,
measure settings and the tracer's commit): a rerun computes only the missing cells.

A cell whose accelerator raises (an invalid parameter value, out of memory) or whose workers
crash gets an error row; the other cells go on. Timed measures (build, speed, render) run one at
a time per worker process (distributed.TIMING_LOCK), with `threads` threads; a ratio (against
Embree) is taken only between timings interleaved inside one task.
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from itertools import product
from pathlib import Path

import numpy as np

from . import distributed
from .scene import accelerator_params, accelerators
from .sceneio import (REQUIRED, SceneFileError, Where, _describe, choice, depth, load_scene,
                      nonnegative_int, positive_int, read_table, samples, string)

MEASURES = ("counters", "hits", "build", "speed", "render")
EMBREE = "embree"        # the pseudo-accelerator: Intel Embree through reference.embree
PRECISIONS = ("float32", "float64")

# Columns of each measure; TIMING are those that depend on the machine and its load.
MEASURE_COLUMNS = {
    "counters": ["nodes_mean", "nodes_p99", "cells_mean", "cells_p99", "prims_mean", "prims_p99",
                 "siblings_mean", "siblings_p99"],
    "hits": ["hits_rays", "hits", "hit_miss", "hit_miss_ties", "prim", "prim_ties", "n_t_over",
             "t_err_max", "skipped_geoms"],
    "build": ["build_s", "memory_bytes", "nodes", "leaves"],
    "speed": ["speed_rays", "threads", "repeats", "rays_s_median", "rays_s_min", "rays_s_max",
              "over_embree"],
    "render": ["render_size", "spp", "max_depth", "render_s", "render_max_abs", "de2000_mean",
               "de2000_p99"],
}
TIMING_COLUMNS = {"build_s", "rays_s_median", "rays_s_min", "rays_s_max", "over_embree",
                  "render_s"}
CELL_COLUMNS = ["scene", "tessellate", "accel", "params", "precision"]
MACHINE_COLUMNS = ["host", "cpu", "cores"]
PLOTTED = {"counters": "prims_mean", "hits": "hit_miss", "build": "memory_bytes",
           "speed": "rays_s_median", "render": "de2000_mean"}

# ---- the spec ------------------------------------------------------------------------------
def _one_or_list(parse, expected: str):
    """A parser of one value or a non-empty list of them -> a list."""
    def read(value, where: Where):
        if isinstance(value, list):
            if not value:
                raise where.error(f"expected {expected} or a non-empty list of them, got []")
            return [parse(v, where.index(i)) for i, v in enumerate(value)]
        return [parse(value, where)]
    read.expected = f"{expected} or a list of them"
    return read


def _measures(value, where: Where):
    names = _one_or_list(choice(list(MEASURES)), "a measure")(value, where)
    return [m for m in MEASURES if m in names]      # canonical order, no repeats


_measures.expected = "a list of measures: " + ", ".join(MEASURES)


def _name(value, where: Where):
    name = string(value, where)
    if not name or not all(c.isalnum() or c in "_-." for c in name) or name.startswith("."):
        raise where.error(f"expected a file-name-safe name (letters, digits, _ - .), got {name!r}")
    return name


_name.expected = "a name"

RAY_KINDS = {
    "camera": {"kind": (string, "camera"), "width": (positive_int, 160),
               "height": (positive_int, 120)},
    "random": {"kind": (string, "random"), "count": (positive_int, 100000),
               "seed": (nonnegative_int, 1)},
}


def _rays(value, where: Where) -> dict:
    if not isinstance(value, dict):
        raise where.error(f"expected a table such as {{ kind = \"camera\", width = 160, "
                          f"height = 120 }}, got {_describe(value)}")
    kind = choice(list(RAY_KINDS))(value.get("kind", "camera"), where.at("kind"))
    return read_table(value, RAY_KINDS[kind], where)


_rays.expected = "a rays table"

RENDER_KEYS = {"width": (positive_int, 160), "height": (positive_int, 120), "spp": (samples, 1),
               "max_depth": (depth, 5)}


def _render(value, where: Where) -> dict:
    return read_table(value, RENDER_KEYS, where)


_render.expected = "a render table"

SWEEP_KEYS = {
    "name": (_name, REQUIRED),
    "measures": (_measures, ["counters", "hits", "build", "speed"]),
    "rays": (_rays, {"kind": "camera", "width": 160, "height": 120}),
    "precision": (_one_or_list(choice(list(PRECISIONS)), "a precision"), ["float64"]),
    "repeats": (positive_int, 5),
    "threads": (positive_int, 1),
    "hits_rays": (positive_int, 1000),
    "render": (_render, dict(width=160, height=120, spp=1, max_depth=5)),
}
SCENE_KEYS = {"file": (string, REQUIRED), "name": (_name, None),
              "tessellate": (_one_or_list(positive_int, "a positive integer"), None)}


@dataclass
class SceneVariant:
    """One scene of the sweep at one tessellation: the loaded scene and a digest of its content."""
    name: str
    tessellate: int | None
    scene: object
    camera: object
    digest: str


@dataclass
class Cell:
    scene: int                   # index into Sweep.scenes
    accel: str
    params: dict
    precision: str


@dataclass
class Sweep:
    file: Path
    name: str
    measures: list
    rays: dict
    precisions: list
    repeats: int
    threads: int
    hits_rays: int
    render: dict
    scenes: list = field(default_factory=list)          # SceneVariant
    accels: dict = field(default_factory=dict)          # name -> {param: [values]}
    cells: list = field(default_factory=list)

    def settings(self) -> dict:
        """What every cell's measures depend on besides the cell itself."""
        return dict(measures=self.measures, rays=self.rays, repeats=self.repeats,
                    threads=self.threads, hits_rays=self.hits_rays, render=self.render,
                    embree=EMBREE in self.accels)


def format_params(params: dict) -> str:
    return " ".join(f"{k}={v}" for k, v in params.items())


def _param_value(value, definition: dict, where: Where):
    """Check a parameter value's type against tr.accelerator_params (ranges are the core's:
    a value out of range gives the cell an error row)."""
    kind = definition["type"]
    ok = {"int": isinstance(value, int) and not isinstance(value, bool),
          "real": isinstance(value, (int, float)) and not isinstance(value, bool),
          "choice": isinstance(value, str)}.get(kind, True)
    if not ok:
        expected = {"int": "an integer", "real": "a number",
                    "choice": "one of " + ", ".join(repr(c) for c in
                                                    (definition["choices"] or "").split("|"))}[kind]
        raise where.error(f"expected {expected}, got {_describe(value)}")
    return value


def embree_available() -> bool:
    try:
        import embreex  # noqa: F401
        from reference import embree  # noqa: F401
    except ImportError:
        return False
    return True


def _read_accelerators(raw, where: Where) -> dict:
    if raw is None:
        return {name: {} for name in accelerators()}
    if not isinstance(raw, dict):
        raise where.error(f"expected a table [accelerators.NAME], got {_describe(raw)}")
    valid = accelerators() + [EMBREE]
    out = {}
    for name, table in raw.items():
        w = where.at(name)
        if name not in valid:
            raise w.error(f"unknown accelerator; valid: {', '.join(valid)}")
        if not isinstance(table, dict):
            raise w.error(f"expected a table of parameters, got {_describe(table)}")
        if name == EMBREE:
            if table:
                raise w.at(next(iter(table))).error("unknown key; embree takes no parameters")
            if not embree_available():
                raise w.error("needs embreex and the reference package (the [reference] extra: "
                              "pip install -e '.[reference]')")
            out[name] = {}
            continue
        defs = accelerator_params(name)
        params = {}
        for pname, value in table.items():
            pw = w.at(pname)
            if pname not in defs:
                raise pw.error(f"unknown parameter of {name}; valid: {', '.join(defs) or 'none'}")
            values = value if isinstance(value, list) else [value]
            if not values:
                raise pw.error("expected a value or a non-empty list of values, got []")
            params[pname] = [_param_value(v, defs[pname],
                                          pw.index(i) if isinstance(value, list) else pw)
                             for i, v in enumerate(values)]
        out[name] = params
    return out


def load_sweep(path) -> Sweep:
    """Read and check a sweep spec, load its scenes and list its cells. Raises SceneFileError
    (a ValueError) naming the file and key path."""
    path = Path(path)
    top = Where(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise top.error("file not found") from None
    except OSError as exc:
        raise top.error(f"cannot read: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise top.error(f"not valid TOML: {exc}") from None
    for key in raw:
        if key not in ("sweep", "scenes", "accelerators"):
            raise top.at(key).error("unknown key; valid keys: sweep, scenes, accelerators")
    if "sweep" not in raw:
        raise top.at("sweep").error("missing required table [sweep] (name = \"...\")")
    s = read_table(raw["sweep"], SWEEP_KEYS, top.at("sweep"))
    sweep = Sweep(path, s["name"], s["measures"], s["rays"], s["precision"], s["repeats"],
                  s["threads"], s["hits_rays"], s["render"])
    sweep.accels = _read_accelerators(raw.get("accelerators"), top.at("accelerators"))

    scenes = raw.get("scenes")
    if not isinstance(scenes, list) or not scenes:
        raise top.at("scenes").error("expected at least one [[scenes]] entry with file = \"...\"")
    for i, entry in enumerate(scenes):
        w = top.at("scenes").index(i)
        e = read_table(entry, SCENE_KEYS, w)
        file = (path.parent / e["file"])
        if not file.is_file():
            raise w.at("file").error(f"scene file not found: {file}")
        for t in e["tessellate"] or [None]:
            scene, camera, _ = load_scene(file, tessellate=t)
            name = e["name"] or file.stem
            sweep.scenes.append(SceneVariant(name, t, scene, camera, scene_digest(scene, camera)))
    sweep.cells = list_cells(sweep)
    return sweep


def list_cells(sweep: Sweep) -> list:
    cells = []
    for si in range(len(sweep.scenes)):
        for accel, params in sweep.accels.items():
            if accel == EMBREE:          # Embree is float32 only and has no parameters
                cells.append(Cell(si, accel, {}, "float32"))
                continue
            names = list(params)
            for values in product(*(params[n] for n in names)):
                for precision in sweep.precisions:
                    cells.append(Cell(si, accel, dict(zip(names, values)), precision))
    return cells


def scene_digest(scene, camera) -> str:
    """A hash of everything a cell reads from its scene: geometry, materials, lights, camera."""
    h = hashlib.sha256()
    for g in scene.geometries:
        h.update(repr((g.kind, g.material, g.smooth)).encode())
        for a in (g.vertices, g.faces, g.normals, g.params):
            h.update(b"-" if a is None else np.ascontiguousarray(a).tobytes())
    for p, i in scene.lights:
        h.update(np.concatenate([p, i]).tobytes())
    h.update(repr((tuple(camera.origin), tuple(camera.target), tuple(camera.up),
                   camera.fov)).encode())
    return h.hexdigest()


def code_version() -> str:
    """The tracer's commit (with a hash of uncommitted changes to it), or its package version
    outside a git checkout."""
    from . import __version__
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                              text=True, timeout=10)
        if head.returncode != 0:
            return __version__
        diff = subprocess.run(["git", "diff", "HEAD", "--", "tracer", "reference"], cwd=root,
                              capture_output=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return __version__
    version = head.stdout.strip()
    return version + ("+" + hashlib.sha256(diff).hexdigest()[:12] if diff else "")


def cell_key(sweep: Sweep, cell: Cell, version: str) -> str:
    v = sweep.scenes[cell.scene]
    inputs = dict(scene=v.digest, accel=cell.accel, params=cell.params, precision=cell.precision,
                  settings=sweep.settings(), version=version)
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()[:20]


# ---- measuring one cell (runs on a worker) ------------------------------------------------------
def make_rays(scene, camera, rays: dict):
    if rays["kind"] == "camera":
        O, D = camera.rays(rays["width"], rays["height"])
        return O.reshape(-1, 3), D.reshape(-1, 3)
    lo, hi = scene.bounds()
    rng = np.random.default_rng(rays["seed"])
    O = rng.uniform(lo, hi, (rays["count"], 3))
    D = rng.normal(size=(rays["count"], 3))
    return O, D / np.linalg.norm(D, axis=1, keepdims=True)


def _subset(n: int, k: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, k)).astype(np.int64))


def _stats(a) -> tuple[float, float]:
    a = np.asarray(a, np.float64)
    return float(a.mean()), float(np.percentile(a, 99))


def _hits_row(report: dict) -> dict:
    return {k: report[k] for k in ("hit_miss", "hit_miss_ties", "prim", "prim_ties", "n_t_over",
                                   "t_err_max")}


def _timed_rounds(fns: dict, repeats: int) -> dict:
    """name -> list of wall times, after one warm-up round, the fns run in turn in each round."""
    for fn in fns.values():
        fn()
    times = {n: [] for n in fns}
    for _ in range(repeats):
        for n, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[n].append(time.perf_counter() - t0)
    return times


_reference_images: dict = {}    # (scene digest, render settings) -> brute-force float64 image


def measure_cell(variant: SceneVariant, cell: Cell, settings: dict) -> dict:
    """The row of one cell: its measures and the machine it ran on. Raises what the tracer
    raises (the caller makes an error row of it)."""
    from .render import render

    scene, camera = variant.scene, variant.camera
    row = dict(distributed.machine())
    O, D = make_rays(scene, camera, settings["rays"])
    try:
        if cell.accel == EMBREE:
            row.update(_measure_embree(scene, O, D, settings))
            return row
        kw = dict(accel=cell.accel, precision=cell.precision, **cell.params)
        measures = settings["measures"]
        if "build" in measures:
            with distributed.TIMING_LOCK:
                st = scene.build(cell.accel, cell.precision, **cell.params)
            row.update(build_s=st["time"], memory_bytes=int(st["memory"]), nodes=int(st["nodes"]),
                       leaves=int(st["leaves"]))
        if "counters" in measures:
            h = scene.intersect(O, D, stats=True, threads=1, **kw)
            for name, a in (("nodes", h.nodes_visited), ("cells", h.cells_visited),
                            ("prims", h.prims_tested), ("siblings", h.max_siblings)):
                if name != "siblings" or a.any():
                    row[f"{name}_mean"], row[f"{name}_p99"] = _stats(a)
        if "hits" in measures:
            from reference import compare
            idx = _subset(len(O), settings["hits_rays"])
            o, d = O[idx], D[idx]
            ours = scene.intersect(o, d, threads=1, **kw)
            brute = scene.intersect(o, d, accel="brute", precision=cell.precision, threads=1)
            row.update(hits_rays=len(idx), hits=int(np.count_nonzero(ours.geom_id >= 0)),
                       **_hits_row(compare.hits(ours, brute, o, d, scene=scene)))
        if "speed" in measures:
            threads = settings["threads"]
            fns = {"ours": lambda: scene.intersect(O, D, threads=threads, **kw)}
            if settings["embree"]:
                fns.update(_embree_fns(scene, O, D, threads))
            with distributed.TIMING_LOCK:
                times = _timed_rounds(fns, settings["repeats"])
            rates = len(O) / np.asarray(times["ours"])
            row.update(speed_rays=len(O), threads=threads, repeats=settings["repeats"],
                       rays_s_median=float(np.median(rates)), rays_s_min=float(rates.min()),
                       rays_s_max=float(rates.max()))
            if "embree" in times:
                row["over_embree"] = float(np.median(times["embree"]) / np.median(times["ours"]))
        if "render" in measures:
            r = settings["render"]
            rs = dict(spp=r["spp"], max_depth=r["max_depth"], threads=settings["threads"],
                      progress=False)
            key = (variant.digest, json.dumps(r, sort_keys=True))
            if key not in _reference_images:
                _reference_images.clear()
                _reference_images[key] = render(scene, camera, r["width"], r["height"],
                                                accel="brute", precision="float64", **rs)
            ref = _reference_images[key]
            with distributed.TIMING_LOCK:
                t0 = time.perf_counter()
                image = render(scene, camera, r["width"], r["height"], accel=cell.accel,
                               precision=cell.precision, accel_params=cell.params, **rs)
                row["render_s"] = time.perf_counter() - t0
            row.update(render_size=f"{r['width']}x{r['height']}", spp=r["spp"],
                       max_depth=r["max_depth"],
                       render_max_abs=float(np.abs(image.astype(np.float64) - ref).max()))
            try:
                from reference import compare
                de = compare.delta_e_2000(image, ref)
                row.update(de2000_mean=float(de.mean()), de2000_p99=float(np.percentile(de, 99)))
            except ImportError:      # colour-science (the [reference] extra) is missing
                pass
    finally:
        scene._accels.clear()        # the scene stays on the worker; its structures need not
    return row


def _embree_fns(scene, O, D, threads) -> dict:
    from reference import embree
    tri, _ = embree.triangle_scene(scene)
    O32, D32 = embree.round_rays(O, D)
    embree.intersect(tri, O32[:1], D32[:1])       # build and commit before timing
    return {"embree": lambda: embree.intersect(tri, O32, D32, threads=threads)}


def _measure_embree(scene, O, D, settings) -> dict:
    """Embree's cell: its hits against the tracer's brute force (float64, the same float32
    triangles and rays, tie rules of reference.compare.hits) and its speed."""
    from reference import compare, embree
    tri, _ = embree.triangle_scene(scene)
    row = {}
    if "hits" in settings["measures"]:
        idx = _subset(len(O), settings["hits_rays"])
        o, d = embree.round_rays(O[idx], D[idx])
        ref = embree.intersect(tri, o, d)
        ours = tri.intersect(o, d, accel="brute", precision="float64", threads=1)
        row.update(hits_rays=len(idx), hits=int(np.count_nonzero(np.asarray(ref.geom_id) >= 0)),
                   skipped_geoms=len(embree.mesh_geometries(scene)[1]),
                   **_hits_row(compare.hits(ours, ref, o, d, scene=tri)))
    if "speed" in settings["measures"]:
        threads = settings["threads"]
        with distributed.TIMING_LOCK:
            times = _timed_rounds(_embree_fns(scene, O, D, threads), settings["repeats"])
        rates = len(O) / np.asarray(times["embree"])
        row.update(speed_rays=len(O), threads=threads, repeats=settings["repeats"],
                   rays_s_median=float(np.median(rates)), rays_s_min=float(rates.min()),
                   rays_s_max=float(rates.max()))
    return row


def run_cell(variant: SceneVariant, cell: Cell, settings: dict) -> dict:
    """measure_cell, with a ValueError or MemoryError (an invalid parameter value, a scene too
    big for the accelerator) turned into an error row made where it happened."""
    try:
        return dict(status="ok", **measure_cell(variant, cell, settings))
    except (ValueError, MemoryError) as exc:
        return dict(status="error", error=f"{type(exc).__name__}: {exc}", **distributed.machine())


# ---- running a sweep -------------------------------------------------------------------------
@dataclass
class Outcome:
    rows: list
    computed: int
    cached: int
    errors: int
    files: list


def run_sweep(spec, out_dir, ex=None, retry_errors: bool = False, progress=None) -> Outcome:
    """Run (or resume) the sweep in `spec` (a path or a Sweep) into out_dir on the executor `ex`
    (default: in this process). Returns the rows in cell order and what was computed."""
    sweep = spec if isinstance(spec, Sweep) else load_sweep(spec)
    ex = ex or distributed.InProcess()
    out_dir = Path(out_dir)
    cache = out_dir / f"{sweep.name}.cells"
    cache.mkdir(parents=True, exist_ok=True)
    version = code_version()
    settings = sweep.settings()
    keys = [cell_key(sweep, c, version) for c in sweep.cells]
    rows: list = [None] * len(sweep.cells)
    for i, key in enumerate(keys):
        f = cache / f"{key}.json"
        if f.is_file():
            try:
                row = json.loads(f.read_text())
            except (OSError, json.JSONDecodeError):
                continue                       # a damaged cell file: compute it again
            if not (retry_errors and row.get("status") == "error"):
                rows[i] = row
    todo = [i for i, r in enumerate(rows) if r is None]
    cached = len(rows) - len(todo)

    if todo:
        shared = {}
        for i in todo:
            s = sweep.cells[i].scene
            if s not in shared:
                v = sweep.scenes[s]
                shared[s] = ex.share(SceneVariant(v.name, v.tessellate,
                                                  distributed.portable(v.scene), v.camera,
                                                  v.digest))
        calls = [(shared[sweep.cells[i].scene], sweep.cells[i], settings) for i in todo]
        bar = _bar(len(sweep.cells), cached, progress)
        for j, out in ex.run(run_cell, calls):
            i = todo[j]
            if isinstance(out, distributed.Failed):    # its workers died, or an unexpected error
                out = dict(status="error", error=str(out))
            row = _identity(sweep, sweep.cells[i]) | out | {"key": keys[i]}
            (cache / f"{keys[i]}.json").write_text(json.dumps(row))
            rows[i] = row
            if bar is not None:
                bar.update(1)
        if bar is not None:
            bar.close()
    files = write_outputs(sweep, rows, out_dir, ex)
    return Outcome(rows, len(todo), cached, sum(r["status"] == "error" for r in rows), files)


def _identity(sweep: Sweep, cell: Cell) -> dict:
    v = sweep.scenes[cell.scene]
    return dict(scene=v.name, tessellate=v.tessellate or "", accel=cell.accel,
                params=format_params(cell.params), precision=cell.precision,
                **{f"param_{k}": val for k, val in cell.params.items()})


def _bar(total, done, progress):
    if progress is False:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, initial=done, unit="cell", desc="sweep", leave=False)


# ---- outputs --------------------------------------------------------------------------------
def columns(sweep: Sweep, rows: list) -> list:
    params = sorted({k for r in rows for k in r if k.startswith("param_")})
    cols = CELL_COLUMNS + params + ["status", "error"]
    for m in sweep.measures:
        cols += MEASURE_COLUMNS[m]
    return cols + MACHINE_COLUMNS + ["key"]


def _fmt(value) -> str:
    if value is None or value == "":
        return ""
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.4g}" if abs(value) < 1e5 else f"{value:.3e}"
    return str(value)


def markdown_table(rows: list, cols: list) -> str:
    cols = [c for c in cols if any(r.get(c) not in (None, "") for r in rows)]
    lines = ["| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
    lines += ["| " + " | ".join(_fmt(r.get(c)).replace("|", "\\|") for c in cols) + " |"
              for r in rows]
    return "\n".join(lines)


def write_outputs(sweep: Sweep, rows: list, out_dir: Path, ex) -> list:
    cols = columns(sweep, rows)
    csv_path = out_dir / f"{sweep.name}.csv"
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({c: r.get(c, "") for c in cols})
    csv_path.write_text(buf.getvalue())

    ok = [r for r in rows if r["status"] == "ok"]
    errors = [r for r in rows if r["status"] != "ok"]
    ident = CELL_COLUMNS
    hosts = sorted({(r.get("host"), r.get("cpu"), r.get("cores")) for r in rows if r.get("host")})
    parts = [f"# Sweep {sweep.name}", "",
             f"Spec: `{sweep.file}`; {len(rows)} cells ({len(errors)} errors); rays: "
             + ", ".join(f"{k} = {v}" for k, v in sweep.rays.items())
             + f"; code {code_version()[:12]}; run on: {ex.description}.",
             "Machines: " + "; ".join(f"{h} ({c}, {n} cores)" for h, c, n in hosts) + "."
             if hosts else "", ""]
    notes = {"counters": "Per ray, mean and 99th percentile (one thread).",
             "hits": "Disagreements with brute force on a subset of the rays, in the same "
                     "precision (embree: Embree against float64 brute force on the same float32 "
                     "triangles and rays, its scene without the skipped_geoms analytic shapes), "
                     "with the tie rules of reference.compare.hits.",
             "build": "One build; memory of the accelerator's structure.",
             "speed": "Rays per second: median, min and max of interleaved repeats after a "
                      "warm-up; over_embree = Embree's time / ours, timed in the same task.",
             "render": "Whitted render time and its error against the brute-force float64 "
                       "render of the same settings (CIEDE2000 needs colour-science)."}
    for m in sweep.measures:
        extra = ["host"] if any(c in TIMING_COLUMNS for c in MEASURE_COLUMNS[m]) else []
        measured = [r for r in ok if any(r.get(c) not in (None, "") for c in MEASURE_COLUMNS[m])]
        parts += [f"## {m}", "", notes[m], "",
                  markdown_table(measured, ident + MEASURE_COLUMNS[m] + extra), ""]
    if errors:
        parts += ["## errors", "", markdown_table(errors, ident + ["error", "host"]), ""]
    md_path = out_dir / f"{sweep.name}.md"
    md_path.write_text("\n".join(parts))
    files = [csv_path, md_path]
    plot = plot_sweep(sweep, ok, out_dir / f"{sweep.name}.png")
    return files + ([plot] if plot else [])


def plot_sweep(sweep: Sweep, rows: list, path: Path):
    """A bar chart per measure of its headline column, one bar per cell; None without
    matplotlib or rows."""
    measures = [m for m in sweep.measures if any(r.get(PLOTTED[m]) not in (None, "") for r in rows)]
    if not measures:
        return None
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    labels = [" ".join(str(r[c]) for c in CELL_COLUMNS if r.get(c) not in (None, "")) for r in rows]
    size = (4.5 * len(measures), 0.8 + 0.22 * len(rows))
    fig, axes = plt.subplots(1, len(measures), figsize=size, squeeze=False, sharey=True)
    y = np.arange(len(rows))
    for ax, m in zip(axes[0], measures):
        col = PLOTTED[m]
        values = [float(r[col]) if r.get(col) not in (None, "") else np.nan for r in rows]
        ax.barh(y, values, color="C0")
        ax.set_xlim(left=0)
        ax.set_title(f"{m}: {col}", fontsize=9)
        ax.tick_params(labelsize=7)
    axes[0][0].set_yticks(y, labels)
    axes[0][0].invert_yaxis()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# ---- command line ----------------------------------------------------------------------------
def add_parser(commands) -> None:
    """`tracer sweep` on the subparsers of tracer.cli."""
    p = commands.add_parser("sweep", help="run a matrix of scenes x accelerators x parameters",
                            description="Run (or resume) a sweep spec (docs/sweeps.md): writes "
                            "OUTDIR/NAME.csv, NAME.md and NAME.png.")
    p.add_argument("spec", type=Path, metavar="SWEEP.toml")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="OUTDIR")
    p.add_argument("--retry-errors", action="store_true",
                   help="compute again the cells that have error rows")
    distributed.add_options(p)
    p.set_defaults(run=run_command)


def run_command(args) -> int:
    try:
        sweep = load_sweep(args.spec)
    except SceneFileError as exc:
        print(f"tracer: error: {exc}", file=sys.stderr)
        return 2
    try:
        with distributed.executor(args.workers, args.scheduler) as ex:
            out = run_sweep(sweep, args.output, ex, retry_errors=args.retry_errors)
    except ValueError as exc:       # no Dask, an unreachable scheduler
        print(f"tracer: error: {exc}", file=sys.stderr)
        return 2
    print(f"{sweep.name}: {len(out.rows)} cells, {out.computed} computed, {out.cached} from the "
          f"cache, {out.errors} errors -> " + ", ".join(str(f) for f in out.files))
    return 0

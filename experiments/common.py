"""What every experiment shares: the results header, Markdown + CSV tables, timing by median
of repeats, the check of hits against brute force before a configuration is timed, and
progress bars that Ctrl-C can stop cleanly."""
from __future__ import annotations

import csv
import datetime
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "results"
SCENES = Path(__file__).resolve().parent / "scenes"


def commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                             text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return out.stdout.strip() + ("+dirty" if dirty else "") if out.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def command() -> str:
    argv = sys.argv[:]
    prog = "-m experiments" if argv and argv[0].endswith("__main__.py") else shlex.quote(argv[0] if argv else "")
    return " ".join(["python", prog] + [shlex.quote(a) for a in argv[1:]])


def header(title: str, params: dict) -> str:
    """The block every results file starts with."""
    lines = [f"# {title}", "",
             f"- command: `{command()}`",
             f"- commit: {commit()}",
             f"- machine: {machine()}",
             f"- date: {datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}",
             "- parameters: " + ", ".join(f"{k}={v}" for k, v in params.items()), ""]
    return "\n".join(lines)


def fmt(value) -> str:
    if isinstance(value, (float, np.floating)):
        if value == 0 or not np.isfinite(value):
            return str(float(value))
        a = abs(value)
        return f"{value:.3g}" if a < 1e-2 or a >= 1e5 else f"{value:.3f}".rstrip("0").rstrip(".")
    return str(value)


def markdown_table(rows: list[dict], columns: list[str]) -> str:
    out = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        out.append("| " + " | ".join(fmt(r.get(c, "")) for c in columns) + " |")
    return "\n".join(out) + "\n"


def write_results(name: str, title: str, params: dict, sections: list[tuple[str, list[dict], list[str]]],
                  text: str = "", out_dir: Path | None = None, csv_rows: list[dict] | None = None) -> Path:
    """results/NAME.md (header, text, one table per section) and results/NAME.csv (the rows of
    all sections, or csv_rows), each headed by the command, commit, machine, date, parameters."""
    out_dir = Path(out_dir or RESULTS)
    out_dir.mkdir(parents=True, exist_ok=True)
    md = [header(title, params)]
    if text:
        md.append(text.strip() + "\n")
    for heading, rows, columns in sections:
        if heading:
            md.append(f"## {heading}\n")
        md.append(markdown_table(rows, columns))
    path = out_dir / f"{name}.md"
    path.write_text("\n".join(md))
    rows = csv_rows if csv_rows is not None else [dict(section=h, **r) for h, rs, _ in sections for r in rs]
    with open(out_dir / f"{name}.csv", "w", newline="") as f:
        for line in header(title, params).splitlines():
            if line.strip():
                f.write("# " + line.lstrip("# ") + "\n")
        keys = list(dict.fromkeys(k for r in rows for k in r))
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: fmt(v) if isinstance(v, float) else v for k, v in r.items()})
    return path


def median_time(fn, repeats: int = 3, warmup: int = 1) -> float:
    """Median wall time of fn() over `repeats` runs after `warmup` untimed runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def hit_disagreements(scene, origins, directions, accel, precision="float64", rtol=1e-9, **params) -> int:
    """Rays whose closest hit differs from brute force's: hit/miss, or another primitive at
    another distance (a tie at one point on a shared edge is not a disagreement)."""
    ref = scene.intersect(origins, directions, accel="brute", precision=precision)
    got = scene.intersect(origins, directions, accel=accel, precision=precision, **params)
    hit_r, hit_g = ref.geom_id >= 0, got.geom_id >= 0
    differ = hit_r != hit_g
    both = hit_r & hit_g
    other = both & ((ref.geom_id != got.geom_id) | (ref.prim_id != got.prim_id))
    gap = np.abs(got.t - ref.t) > rtol * np.maximum(np.abs(ref.t), 1e-300)
    return int(np.count_nonzero(differ | (other & gap)))


def progress(iterable, **kw):
    """tqdm when it is installed, the plain iterable otherwise."""
    try:
        from tqdm import tqdm
    except ImportError:
        return iterable
    return tqdm(iterable, leave=False, **kw)

"""The paper's quadrant path finder (section 2.1.1) against an exact 2-D traversal.

    python experiments/quadrant_table.py [--rays 10000] [--seed 1] [--out results/quadrant_table.md]
    python -m experiments quadrant_table [--quick]      (once listed in experiments/__main__.py)

The area is normalised to the unit square, so NS is x = 1/2, WE is y = 1/2, the paper's t is
the y where a ray meets NS and q the x where it meets WE. All arithmetic is exact (rationals),
so every disagreement found is the table's, not rounding's.

Three path finders are compared with the exact traversal (the quadrants of the pieces of
positive length the ray cuts out of the square, in order):
  * the paper's table as printed (section 2.1.1, transcribed row by row below), applied to
    every origin quadrant through the mirror symmetry, under two readings of t and q ("line":
    where the ray's line meets NS / WE, even behind the origin; "ray": only ahead of it) and
    two readings of the pre-test the text puts before the table ("= 0" as printed: both dot
    products zero -> own quadrant; "< 0", the likely OCR loss: both negative);
  * the completed table that tracer/csrc/accel_quadrant.c implements (same branches, the
    missing rows filled in), which must agree everywhere.
Numbering (docs/accelerators.md): quadrant = (x >= 1/2) + 2 (y >= 1/2); the paper's y points
down the screen, so y = 0 is the north edge; interior vectors S = +y, N = -y, E = +x, W = -x;
quadrant 0 owns S and E, 1 owns S and W, 2 owns N and E, 3 owns N and W.
"""
from __future__ import annotations

import argparse
import datetime
import os
import random
import sys
import time
from fractions import Fraction as Fr
from pathlib import Path

try:
    from .common import command, commit, machine
except ImportError:     # run as a script: python experiments/quadrant_table.py
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from experiments.common import command, commit, machine

HALF = Fr(1, 2)
INF = float("inf")


# ---- geometry ------------------------------------------------------------------------------
def origin_quadrant(o, d):
    """Quadrant of the origin; a point on NS / WE belongs to the side the ray moves into
    (the high side when it runs along the line), as in accel_quadrant.c."""
    bu = o[0] > HALF or (o[0] == HALF and d[0] >= 0)
    bv = o[1] > HALF or (o[1] == HALF and d[1] >= 0)
    return int(bu) | int(bv) << 1


def closed_quadrants(p):
    """Every closed quadrant holding point p."""
    us = [0] if p[0] < HALF else [1] if p[0] > HALF else [0, 1]
    vs = [0] if p[1] < HALF else [1] if p[1] > HALF else [0, 1]
    return {u | v << 1 for u in us for v in vs}


def exit_param(o, d):
    """Largest s >= 0 with o + s d in the closed unit square (o inside it)."""
    s = None
    for k in range(2):
        if d[k] != 0:
            sk = ((1 if d[k] > 0 else 0) - o[k]) / d[k]
            s = sk if s is None else min(s, sk)
    return s


def exact_path(o, d):
    """(quadrants crossed over pieces of positive length, in order; quadrants touched at all)."""
    if d[0] == 0 and d[1] == 0:
        q = origin_quadrant(o, d)
        return [q], closed_quadrants(o) | {q}
    s_end = exit_param(o, d)
    cuts = {Fr(0), s_end}
    for k in range(2):
        if d[k] != 0:
            s = (HALF - o[k]) / d[k]
            if 0 < s < s_end:
                cuts.add(s)
    cuts = sorted(cuts)
    path, touched = [], set()
    for a, b in zip(cuts, cuts[1:]):
        m = (a + b) / 2
        p = (o[0] + m * d[0], o[1] + m * d[1])
        q = origin_quadrant(p, d)
        if not path or path[-1] != q:
            path.append(q)
    for s in cuts:
        touched |= closed_quadrants((o[0] + s * d[0], o[1] + s * d[1]))
    if not path:
        path = [origin_quadrant(o, d)]
    return path, touched | set(path)


def to_frame(o, d, k):
    """Mirror the ray so that quadrant k becomes quadrant 0."""
    o, d = list(o), list(d)
    for axis in range(2):
        if k >> axis & 1:
            o[axis], d[axis] = 1 - o[axis], -d[axis]
    return o, d


def crossings(o, d, reading):
    """The paper's t (y on NS) and q (x on WE), None where there is no crossing under the
    reading; also the ray parameters sNS, sWE (None if parallel)."""
    sNS = (HALF - o[0]) / d[0] if d[0] != 0 else None
    sWE = (HALF - o[1]) / d[1] if d[1] != 0 else None
    t = o[1] + sNS * d[1] if sNS is not None else None
    q = o[0] + sWE * d[0] if sWE is not None else None
    if reading == "ray":
        t = t if sNS is not None and sNS >= 0 else None
        q = q if sWE is not None and sWE >= 0 else None
    return t, q, sNS, sWE


def cond(x, lo, lo_closed, hi, hi_closed):
    """lo < x < hi with the given closedness; False for a missing value (like NaN)."""
    if x is None:
        return False
    ok_lo = lo == -INF or (x >= lo if lo_closed else x > lo)
    ok_hi = hi == INF or (x <= hi if hi_closed else x < hi)
    return ok_lo and ok_hi


# ---- the paper's table (quadrant 0), as printed ---------------------------------------------
# Each row: (indent, condition, answer). A condition is a string ("v.S < 0", "else",
# "t = q = 0.5") or an interval (var, lo, lo_closed, hi, hi_closed). Answer None: a branch
# that continues; "missing": a branch the printed table leaves empty.
PAPER_ROWS = [
    (0, "v.S < 0", None),
    (1, ("t", 0, False, INF, False), "{0,1}"),
    (1, "else", "{0}"),
    (0, "else", None),
    (1, "v.E < 0", None),
    (2, ("q", 0, False, INF, False), "{0,2}"),
    (2, "else", "{0}"),
    (1, "else", None),
    (2, "t = q = 0.5", "{0,3}"),
    (2, "else", None),
    (3, ("t", 0, False, HALF, False), None),
    (4, ("q", HALF, False, 1, True), "{0,1,3}"),
    (4, "else", None),
    (5, ("q", 1, False, INF, False), "{0,1}"),
    (5, "else", "missing"),
    (3, "else", None),
    (4, ("q", 0, True, HALF, False), None),
    (5, ("t", HALF, False, 1, True), "{0,2,3}"),
    (5, "else", None),
    (6, ("t", 1, False, INF, False), "{0,2}"),
    (6, "else", "missing"),
    (4, "else", "missing"),
]


def paper_table0(vS, vE, t, q):
    """The printed table for quadrant 0, row by row; None where it gives no answer."""
    if vS < 0:
        return [0, 1] if cond(t, 0, False, INF, False) else [0]
    if vE < 0:
        return [0, 2] if cond(q, 0, False, INF, False) else [0]
    if t == HALF and q == HALF:
        return [0, 3]
    if cond(t, 0, False, HALF, False):
        if cond(q, HALF, False, 1, True):
            return [0, 1, 3]
        if cond(q, 1, False, INF, False):
            return [0, 1]
        return None
    if cond(q, 0, True, HALF, False):
        if cond(t, HALF, False, 1, True):
            return [0, 2, 3]
        if cond(t, 1, False, INF, False):
            return [0, 2]
        return None
    return None


def paper_path(o, d, reading, pretest):
    """The printed table applied to the ray's origin quadrant (mirrored into quadrant 0)."""
    k = origin_quadrant(o, d)
    fo, fd = to_frame(o, d, k)
    vS, vE = fd[1], fd[0]          # S = +y, E = +x in quadrant 0's frame
    if pretest == "= 0" and vS == 0 and vE == 0:
        return [k]
    if pretest == "< 0" and vS < 0 and vE < 0:
        return [k]
    if vS == 0 and vE == 0:        # no in-plane component: t and q do not exist
        ans = paper_table0(vS, vE, None, None)
    else:
        t, q, _, _ = crossings(fo, fd, reading)
        ans = paper_table0(vS, vE, t, q)
    return None if ans is None else [j ^ k for j in ans]


def completed_path(o, d):
    """The table as accel_quadrant.c implements it (quad_path), in exact arithmetic."""
    k = origin_quadrant(o, d)
    fo, fd = to_frame(o, d, k)
    vS, vE = fd[1], fd[0]
    if vS <= 0 and vE <= 0:
        return [k]
    t, q, sNS, sWE = crossings(fo, fd, "line")
    t = INF if t is None else t
    q = INF if q is None else q
    if vS < 0:
        ans = [0, 1] if t > 0 else [0]
    elif vE < 0:
        ans = [0, 2] if q > 0 else [0]
    elif vS == 0:
        ans = [0, 1]
    elif vE == 0:
        ans = [0, 2]
    elif sNS == sWE:
        ans = [0, 3]
    elif sNS < sWE:
        ans = [0, 1, 3] if q <= 1 else [0, 1]
    else:
        ans = [0, 2, 3] if t <= 1 else [0, 2]
    return [j ^ k for j in ans]


def no_answer_reason(o, d):
    """Why the printed table has no row for this ray (in the origin quadrant's frame)."""
    fo, fd = to_frame(o, d, origin_quadrant(o, d))
    vS, vE = fd[1], fd[0]
    if vS == 0 and vE == 0:
        return "no in-plane component (v along the projection axis): t and q do not exist"
    if vE == 0:
        return "v parallel to NS (v.E = 0): t does not exist"
    if vS == 0:
        return "v parallel to WE (v.S = 0): q does not exist"
    t, q, _, _ = crossings(fo, fd, "ray")
    return f"other (t = {t}, q = {q})"


def classify(answer, path, touched):
    if answer is None:
        return "no answer"
    if answer == path:
        return "exact"
    a, p = set(answer), set(path)
    if a == p:
        return "wrong order"
    if not p <= a:
        return "missing quadrant"
    if a - p <= touched:
        return "extra, touched at a point"
    return "extra quadrant"


CATEGORIES = ["exact", "extra, touched at a point", "extra quadrant", "wrong order",
              "missing quadrant", "no answer"]
HARMFUL = {"wrong order", "missing quadrant"}


# ---- rays ----------------------------------------------------------------------------------
def ray_set(n_random, seed):
    """Structured rays (lattice origins incl. edges, corners, C and the lines; axis-parallel,
    diagonal and aimed-at-special-point directions) and random rational rays."""
    rays = []
    lattice = [Fr(i, 8) for i in range(9)]
    dirs = [(Fr(a), Fr(b)) for a in range(-2, 3) for b in range(-2, 3)]
    special = [(Fr(a, 2), Fr(b, 2)) for a in range(3) for b in range(3)]
    for x in lattice:
        for y in lattice:
            o = (x, y)
            for d in dirs:
                rays.append((o, d))
            for p in special:
                d = (p[0] - x, p[1] - y)
                if d != (0, 0):
                    rays.append((o, d))
    rng = random.Random(seed)
    den = 1 << 12
    for i in range(n_random):
        o = (Fr(rng.randint(0, den), den), Fr(rng.randint(0, den), den))
        if i % 4 == 0:        # aimed exactly through C from a random point
            d = (HALF - o[0], HALF - o[1])
            if d == (0, 0):
                d = (Fr(1), Fr(0))
        else:
            d = (Fr(rng.randint(-den, den), den), Fr(rng.randint(-den, den), den))
        rays.append((o, d))
    return rays


# ---- derived tables -------------------------------------------------------------------------
def fmt_num(x):
    return {HALF: "0.5"}.get(x, str(x))


def fmt_interval(var, lo, lo_closed, hi, hi_closed):
    if hi == INF:
        return f"{var} {'>=' if lo_closed else '>'} {fmt_num(lo)}"
    if lo == -INF:
        return f"{var} {'<=' if hi_closed else '<'} {fmt_num(hi)}"
    return f"{fmt_num(lo)} {'<=' if lo_closed else '<'} {var} {'<=' if hi_closed else '<'} {fmt_num(hi)}"


def mirror_interval(c, k):
    """The condition of quadrant 0's frame written in quadrant k's own t and q."""
    var, lo, lc, hi, hc = c
    if (var == "t" and k & 2) or (var == "q" and k & 1):     # t' = 1 - t, q' = 1 - q
        return (var, 1 - hi if hi != INF else -INF, hc, 1 - lo if lo != -INF else INF, lc)
    return c


def derived_table(k):
    """The printed table rewritten for origin quadrant k (mirror symmetry)."""
    names = {"S": "N" if k & 2 else "S", "E": "W" if k & 1 else "E"}
    lines = []
    for indent, c, ans in PAPER_ROWS:
        if isinstance(c, tuple):
            text = "if " + fmt_interval(*mirror_interval(c, k))
        elif c == "else":
            text = "else"
        elif c.startswith("v."):
            text = f"if v.{names[c[2]]} < 0"
        else:
            text = "if " + c
        if ans is None:
            pass
        elif ans == "missing":
            text += ":  (empty in the paper)"
        else:
            js = [int(ch) ^ k for ch in ans.strip("{}").split(",")]
            text += ":  Quadrants = {" + ", ".join(map(str, js)) + "}"
        lines.append("    " * indent + text)
    return "\n".join(lines)


# ---- report ---------------------------------------------------------------------------------
def fmt_ray(o, d):
    return f"o = ({o[0]}, {o[1]}), v = ({d[0]}, {d[1]})"


def compare_all(n_random=10000, seed=1):
    rays = ray_set(n_random, seed)
    variants = [(r, p) for r in ("line", "ray") for p in ("= 0", "< 0")]
    counts = {v: dict.fromkeys(CATEGORIES, 0) for v in variants + ["completed"]}
    examples = {v: {} for v in variants + ["completed"]}
    reasons = {v: {} for v in variants}
    for o, d in rays:
        path, touched = exact_path(o, d)
        for v in variants + ["completed"]:
            ans = completed_path(o, d) if v == "completed" else paper_path(o, d, *v)
            cat = classify(ans, path, touched)
            counts[v][cat] += 1
            if cat == "no answer":
                why = no_answer_reason(o, d)
                reasons[v][why] = reasons[v].get(why, 0) + 1
            # A few examples per category, from different origins and origin quadrants.
            ex = examples[v].setdefault(cat, [])
            if cat != "exact" and len(ex) < 4 and all(e[0] != o for e in ex) \
                    and sum(origin_quadrant(e[0], e[1]) == origin_quadrant(o, d) for e in ex) < 2:
                ex.append((o, d, ans, path))
    return rays, variants, counts, examples, reasons


def report(n_random, seed, out):
    t0 = time.perf_counter()
    rays, variants, counts, examples, reasons = compare_all(n_random, seed)
    elapsed = time.perf_counter() - t0
    L = []
    L.append("# Quadrant path finder (paper 2.1.1) against an exact 2-D traversal\n")
    L.append(f"- command: `{command()}`")
    L.append(f"- commit: {commit()}")
    L.append(f"- machine: {machine()}")
    L.append(f"- date: {datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}")
    L.append(f"- parameters: rays={n_random}, seed={seed}")
    L.append(f"- rays: {len(rays)} ({len(rays) - n_random} structured: origins on the 1/8 lattice "
             f"of the area incl. its edges, corners, C and the lines NS, WE, with 24 axis-parallel and "
             f"diagonal directions, the zero in-plane direction and directions aimed exactly at C, "
             f"the corners and the edge midpoints; {n_random} random rational rays, a quarter of "
             f"them aimed exactly through C); exact rational arithmetic; {elapsed:.1f} s\n")
    L.append("Area normalised to the unit square: NS is x = 0.5, WE is y = 0.5, t is the y where the "
             "ray meets NS, q the x where it meets WE. Quadrant = (x >= 0.5) + 2 (y >= 0.5); the "
             "paper's y points down the screen (y = 0 is north). Interior vectors: S = +y, N = -y, "
             "E = +x, W = -x; quadrant 0 owns S and E, 1 owns S and W, 2 owns N and E, 3 owns N and W. "
             "A point on NS or WE belongs to the side the ray moves into.\n")
    L.append("Categories: *exact* = same quadrants in the same order as the exact traversal; "
             "*extra, touched at a point* = also lists a quadrant the ray only touches at a corner "
             "(harmless); *extra quadrant* = lists a quadrant the ray never reaches (costs tests, "
             "harmless for the result); *wrong order*, *missing quadrant* = would lose hits; "
             "*no answer* = the printed table falls through an empty branch.\n")
    L.append("## Results\n")
    head = "| path finder | t, q reading | pre-test | " + " | ".join(CATEGORIES) + " |"
    L.append(head)
    L.append("|" + "---|" * (3 + len(CATEGORIES)))
    for v in variants:
        row = counts[v]
        L.append(f"| paper, as printed | {v[0]} | {v[1]} | " + " | ".join(str(row[c]) for c in CATEGORIES) + " |")
    row = counts["completed"]
    L.append("| completed (accel_quadrant.c) | - | both <= 0 | " + " | ".join(str(row[c]) for c in CATEGORIES) + " |")
    L.append("")
    L.append("Readings: *line* = t, q where the ray's supporting line meets NS / WE (also behind the "
             "origin); *ray* = only crossings ahead of the origin (none otherwise). Pre-test: the "
             "text before the table, *= 0* as printed (\"iguais a zero\": both products zero -> own "
             "quadrant), *< 0* the probable OCR loss (both negative).\n")
    L.append("Why the printed table gives no answer (rows it leaves empty):\n")
    L.append("| t, q reading | pre-test | reason | rays |")
    L.append("|---|---|---|---|")
    for v in variants:
        for why, n in sorted(reasons[v].items(), key=lambda kv: -kv[1]):
            L.append(f"| {v[0]} | {v[1]} | {why} | {n} |")
    L.append("")
    L.append("## Examples of each disagreement\n")
    for v in variants + ["completed"]:
        name = "completed" if v == "completed" else f"paper, {v[0]} reading, pre-test {v[1]}"
        items = [(c, ex) for c, ex in examples[v].items() if c != "exact" and ex]
        if not items:
            continue
        L.append(f"### {name}\n")
        for c, ex in items:
            for o, d, ans, path in ex:
                L.append(f"- {c}: {fmt_ray(o, d)}: table {ans if ans is not None else '-'}, exact {path}")
        L.append("")
    L.append("## The four tables (the printed table for quadrant 0, mirrored)\n")
    L.append("Quadrant k is quadrant 0 mirrored in x when bit 0 of k is set (E becomes W, q becomes "
             "1 - q) and in y when bit 1 is set (S becomes N, t becomes 1 - t); quadrant j of the "
             "answer becomes j ^ k. Rows the paper leaves empty are marked.\n")
    for k in range(4):
        L.append(f"### Origin quadrant {k}\n")
        L.append("```")
        L.append(derived_table(k))
        L.append("```\n")
    text = "\n".join(L) + "\n"
    if out:
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        with open(out, "w") as f:
            f.write(text)
    return text, counts


def run(quick: bool, out_dir) -> None:
    """Entry point of `python -m experiments quadrant_table` (writes out_dir/quadrant_table.md)."""
    text, counts = report(2000 if quick else 10000, 1, os.path.join(str(out_dir), "quadrant_table.md"))
    bad = sum(counts["completed"][c] for c in HARMFUL | {"no answer", "extra quadrant"})
    if bad:
        raise RuntimeError(f"the completed quadrant table disagrees with the exact traversal on {bad} rays")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rays", type=int, default=10000, help="random rays (structured ones are added)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.dirname(
        os.path.abspath(__file__))), "results", "quadrant_table.md"))
    args = ap.parse_args(argv)
    text, counts = report(args.rays, args.seed, args.out)
    print(text)
    bad = sum(counts["completed"][c] for c in HARMFUL | {"no answer", "extra quadrant"})
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())

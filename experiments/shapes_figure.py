"""The figure of docs/shapes.md: the parametrisations of tracer.shapes, rendered by the tracer
with their parameter lines drawn on top.

    python -m experiments.shapes_figure [--quick]

Writes results/shapes.png (and results/shapes.md, which says what each tile shows):
- a grid of superellipsoids, e1 (north-south exponent) down, e2 (east-west) across, each with
  the (eta, omega) lines of its 400-triangle tessellation;
- a row of ruled patches, each with its rulings (s = const, straight, in planes x = const)
  and its v = const curves: a conoid on an elliptic arc, a conoid on a segmental parabolic
  arc, Pluecker's conoid (the serpentine conoid) and a cylindroid from an elliptic to a
  parabolic arc.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

import tracer as tr
from tracer import shapes
from tracer.imageio import write_png

from .common import RESULTS, config, write_results

NAME = "shapes"
QUICK = dict(tile=96, exponents=[0.1, 1.0, 2.5], spp=1)
FULL = dict(tile=150, exponents=[0.1, 0.5, 1.0, 2.0, 2.5], spp=4)

LINE = np.array([0.05, 0.05, 0.08])




def _project(camera, size, P):
    """Pixel (column, row) of world points P (N, 3) in a size x size image of `camera`."""
    f, r, u = camera.frame()
    d = np.asarray(P, float) - np.asarray(camera.origin)
    th = math.tan(math.radians(camera.fov) / 2.0)
    z = d @ f
    return ((d @ r) / (z * th) + 1) * size / 2, (1 - (d @ u) / (z * th)) * size / 2


def _render_tile(add, lines, camera, size, spp, floor=False):
    """Render one shape (added by add(scene)) and draw the visible points of `lines` (a list of
    (M, 3) polylines, world coordinates) on it."""
    s = tr.Scene()
    add(s)
    if floor:
        s.add_mesh([[-4, -4, 0], [4, -4, 0], [4, 4, 0], [-4, 4, 0]], [[0, 1, 2], [0, 2, 3]],
                   material=tr.Diffuse((0.75, 0.75, 0.75)))
    eye = np.asarray(camera.origin)
    s.add_point_light(eye + [1.5, -0.5, 2.5], 2.2 * np.sum(eye ** 2))   # a key light by the eye
    s.add_point_light((-3.0, 2.0, 4.0), 6.0)
    s.add_point_light((0.5, -3.0, -3.0), 5.0)          # a fill from below for the undersides
    img = tr.render(s, camera, size, size, spp=spp, max_depth=2, progress=False).astype(np.float64)
    # Parameter lines: keep the points the camera sees (first hit at their distance).
    P = np.concatenate([np.asarray(p, float) for p in lines])
    o = np.asarray(camera.origin, float)
    d = P - o
    dist = np.linalg.norm(d, axis=1)
    h = s.intersect(np.broadcast_to(o, P.shape), d / dist[:, None])
    visible = h.t >= dist * (1 - 2e-3)
    x, y = _project(camera, size, P[visible])
    i, j = x.astype(int), y.astype(int)
    inside = (i >= 0) & (i < size) & (j >= 0) & (j < size)
    img[j[inside], i[inside]] = LINE
    return img


def _superellipsoid_tile(e1, e2, size, spp):
    se = shapes.Superellipsoid.make(radii=(1, 1, 1), e1=e1, e2=e2, rotation=((0, 0, 1), 25))
    nu, nb = shapes.uv_counts(400)
    lines = []
    dense = np.linspace(0, 1, 400)
    for j in range(1, nb):                                   # latitude rings
        eta = np.pi / 2 - np.pi * j / nb
        lines.append(se.point(np.full(400, eta), -np.pi + 2 * np.pi * dense))
    for i in range(nu):                                      # meridians
        lines.append(se.point(np.pi / 2 - np.pi * dense, np.full(400, -np.pi + 2 * np.pi * i / nu)))
    cam = tr.Camera((2.6, -3.6, 2.2), (0, 0, 0), (0, 0, 1), 36)
    return _render_tile(lambda s: s.add_superellipsoid(radii=(1, 1, 1), e1=e1, e2=e2,
                                                       rotation=((0, 0, 1), 25),
                                                       material=tr.Diffuse((0.85, 0.55, 0.3))),
                        lines, cam, size, spp)


RULED = [   # (label, description, kind, arguments)
    ("conoid (ellipse)", "conoid: elliptic arc to a line at the crown", "conoid", dict()),
    ("conoid (parabola)", "conoid: segmental parabola (arc_angle 60) to a line on the ground",
     "conoid", dict(curve="parabola", arc_angle=60.0, line_height=0.0)),
    ("Pluecker's conoid", "Pluecker's conoid: serpentine curve to a line at mid height", "conoid",
     dict(curve="serpentine", height=2.0, depth=1.0, line_height=1.0)),
    ("cylindroid", "cylindroid: elliptic arc to a lower parabolic arc", "cylindroid",
     dict(height2=0.6)),
]


def _ruled_tile(kind, kw, size, spp):
    patch = getattr(shapes, kind)(**kw)
    lines = []
    dense = np.linspace(0, 1, 300)
    for s in np.linspace(-patch.s1, patch.s1, 13):           # rulings
        lines.append(patch.point(np.full(300, s), dense))
    for v in np.linspace(0, 1, 5):                           # v = const curves (directrices at 0, 1)
        lines.append(patch.point(np.linspace(-patch.s1, patch.s1, 600), np.full(600, v)))
    zmid = 0.5 * sum(patch.z_range())
    cam = tr.Camera((2.7, -3.8, 2.0 + zmid), (0, 0, zmid * 0.8), (0, 0, 1), 38)
    def add(s):
        getattr(s, "add_" + kind)(material=tr.Diffuse((0.5, 0.7, 0.85)), **kw)
    return _render_tile(add, lines, cam, size, spp, floor=True)


LINE_PX = 11        # height of one caption line (Pillow's default font)


def _wrap(text, width):
    """The caption's lines, each at most `width` pixels wide in Pillow's default font (a word
    longer than that gets a line of its own); [text] without Pillow."""
    try:
        from PIL import Image, ImageDraw
    except ImportError:
        return [text]
    draw = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    lines = []
    for word in text.split():
        if lines and draw.textlength(lines[-1] + " " + word) <= width:
            lines[-1] += " " + word
        else:
            lines.append(word)
    return lines


def _label(img, text, band_lines=0):
    """Draw a caption with Pillow when it is installed (the figure works without it): over the
    top of the image, or with band_lines > 0 on a black band of that many lines above it,
    wrapped to the image's width so that no caption runs into the next tile."""
    try:
        from PIL import Image, ImageDraw
    except ImportError:
        return img
    if band_lines:
        img = np.concatenate([np.zeros((LINE_PX * band_lines + 4, img.shape[1], 3)), img], axis=0)
    pil = Image.fromarray((np.clip(img, 0, 1) ** (1 / 2.2) * 255).astype(np.uint8))
    draw = ImageDraw.Draw(pil)
    for i, line in enumerate(_wrap(text, img.shape[1] - 6) if band_lines else [text]):
        draw.text((3, 2 + LINE_PX * i), line, fill=(255, 255, 255))
    return (np.asarray(pil, np.float64) / 255) ** 2.2


def run(quick: bool = False, out_dir: Path = RESULTS, **overrides) -> Path:
    cfg = config(quick, QUICK, FULL, overrides)
    size, exps, spp = cfg["tile"], cfg["exponents"], cfg["spp"]
    rows = []
    for e1 in exps:
        rows.append(np.concatenate([_label(_superellipsoid_tile(e1, e2, size, spp), f"e1={e1} e2={e2}")
                                    for e2 in exps], axis=1))
    grid = np.concatenate(rows, axis=0)
    width = grid.shape[1]
    tile = width // len(RULED)
    band = max(len(_wrap(label, tile - 6)) for label, _, _, _ in RULED)
    ruled = np.concatenate([_label(_ruled_tile(kind, kw, tile, spp), label, band_lines=band)
                            for label, _, kind, kw in RULED], axis=1)
    ruled = np.pad(ruled, ((0, 0), (0, width - ruled.shape[1]), (0, 0)))
    figure = np.concatenate([grid, np.zeros((4, width, 3)), ruled], axis=0)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_png(out_dir / f"{NAME}.png", figure.astype(np.float32))
    tiles = [dict(row=f"superellipsoids, e1 = {e1}", tiles=", ".join(f"e2 = {e2}" for e2 in exps))
             for e1 in exps]
    tiles.append(dict(row="ruled patches", tiles="; ".join(t for _, t, _, _ in RULED)))
    return write_results(NAME, "The shapes of tracer.shapes and their parameter lines", cfg,
                         [("Tiles of results/shapes.png", tiles, ["row", "tiles"])],
                         text="The figure is results/shapes.png; dark lines are parameter lines: "
                              "Barr's (eta, omega) grid of a 400-triangle tessellation on the "
                              "superellipsoids, rulings and v = const curves on the ruled patches.",
                         out_dir=out_dir)


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv[1:]))

"""Renders every shipped scene (experiments/scenes/*.toml) with its own settings into
results/gallery/NAME.png, and lists them with their render times and ray counts in
results/gallery.md."""
from __future__ import annotations

import time
from pathlib import Path

from tracer.imageio import write_image
from tracer.render import render
from tracer.sceneio import load_scene

from .common import SCENES, write_results


def run(quick: bool, out_dir: Path) -> None:
    out_dir = Path(out_dir)
    (out_dir / "gallery").mkdir(parents=True, exist_ok=True)
    rows = []
    for path in sorted(SCENES.glob("*.toml")):
        scene, camera, st = load_scene(path)
        w, h, spp = st["width"], st["height"], st["spp"]
        if quick:
            w, h, spp = w // 2, h // 2, 1
        stats = {}
        t0 = time.perf_counter()
        img = render(scene, camera, w, h, spp=spp, max_depth=st["max_depth"], accel=st["accel"],
                     precision=st["precision"], stats=stats)
        elapsed = time.perf_counter() - t0
        png = out_dir / "gallery" / f"{path.stem}.png"
        write_image(png, img)
        rows.append({"scene": path.stem, "image": f"![{path.stem}](gallery/{png.name})",
                     "size": f"{w}x{h}", "spp": spp, "max_depth": st["max_depth"], "accel": st["accel"],
                     "primitives": sum(len(g.faces) if g.kind == "mesh" else 1 for g in scene.geometries),
                     "time_s": elapsed, "primary": stats["primary"], "shadow": stats["shadow"],
                     "reflected": stats["reflected"], "refracted": stats["refracted"],
                     "mean_radiance": float(img.mean())})
    cols = ["scene", "size", "spp", "max_depth", "accel", "primitives", "time_s", "primary",
            "shadow", "reflected", "refracted", "mean_radiance", "image"]
    write_results("gallery", "Shipped scenes rendered by the tracer",
                  {"quick": quick, "settings": "each scene's [render] table" + (" at half size, 1 spp" if quick else "")},
                  [("", rows, cols)], out_dir=out_dir)

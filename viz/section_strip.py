#!/usr/bin/env python3
"""Crops one plane out of a run's section PNGs (sections/t<ms>ms_<field>.png) at several times
and lays the crops side by side with their times (each keeps its own colour scale, see its
legend in the full PNG), e.g. the swirl forming in the chamber plane:

    python3 viz/section_strip.py OUT/sections tangential 6 8 9 10 11 12 13 14 -o strip.png

--plane picks the panel of `dpisim`'s section layout: `y` (top right, the chamber cross-section
through the inlets, the default), `x` (top left) or `z` (bottom left). Needs Pillow.
"""
import argparse
import sys
from pathlib import Path

from PIL import Image, ImageDraw, ImageFont

# Panels of the 1600 x 1000 section PNG (geometry::sections::render_sections).
PANELS = {"y": (1150, 0, 1600, 470), "x": (0, 0, 1100, 470), "z": (0, 500, 1100, 970)}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folder", type=Path)
    ap.add_argument("field")
    ap.add_argument("times_ms", type=float, nargs="+")
    ap.add_argument("--plane", choices=PANELS, default="y")
    ap.add_argument("--columns", type=int, default=4)
    ap.add_argument("-o", "--output", type=Path, required=True)
    a = ap.parse_args()
    crops = []
    for t in a.times_ms:
        path = a.folder / f"t{t:09.4f}ms_{a.field}.png"
        if not path.is_file():
            sys.exit(f"section_strip: no section {path} (times are those of the run's section interval)")
        im = Image.open(path).convert("RGB")
        if im.size != (1600, 1000):
            sys.exit(f"section_strip: {path} is {im.size[0]} x {im.size[1]}, expected dpisim's 1600 x 1000 layout")
        crop = im.crop(PANELS[a.plane])
        ImageDraw.Draw(crop).text((70, 40), f"t = {t:g} ms", fill=(0, 0, 0), font=ImageFont.load_default(size=28))
        crops.append(crop)
    w, h = crops[0].size
    cols = min(a.columns, len(crops))
    rows = (len(crops) + cols - 1) // cols
    out = Image.new("RGB", (w * cols, h * rows), "white")
    for i, c in enumerate(crops):
        out.paste(c, ((i % cols) * w, (i // cols) * h))
    out.save(a.output)
    print(f"{a.output}: {len(crops)} panels of {a.folder}/*_{a.field}.png, plane {a.plane}")


if __name__ == "__main__":
    main()

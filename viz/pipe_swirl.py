#!/usr/bin/env python3
"""Swirl and core back-flow along the pipe, from one or more z or x mid-plane section VTK files
of a run (sections/t<ms>ms_plane_z.vtk, _plane_x.vtk): per row of cells along the device axis (y) inside the
pipe radius, the axial velocity next to the axis, the row's minimum axial velocity within the
radius, the peak tangential speed and the swirl number

    S = sum(u_ax u_t r^2) / (R sum(u_ax^2 r))        (|r| < R, fluid cells of the row)

(the flux of angular momentum over R times the flux of axial momentum, on the section's line
through the axis: both halves of the line, weighted by |r| as rings would be). Back-flow in the
vortex core shows as a negative axial velocity next to the axis.

    python3 viz/pipe_swirl.py OUT/sections/t0040.0000ms_plane_z.vtk --radius-mm 3.875 --y-mm 8 52

No dependencies beyond the standard library.
"""
import argparse
import sys
from pathlib import Path


def read_vtk(path):
    """The section's grid and its cell fields: (dims, origin, spacing, {name: [values]})."""
    try:
        lines = Path(path).read_text().split("\n")
    except OSError as e:
        sys.exit(f"{path}: cannot read: {e.strerror}")
    head = {}
    fields = {}
    i = 0
    while i < len(lines):
        words = lines[i].split()
        if words and words[0] in ("DIMENSIONS", "ORIGIN", "SPACING"):
            head[words[0]] = [float(w) for w in words[1:4]]
        elif words and words[0] == "CELL_DATA":
            ncell = int(words[1])
        elif words and words[0] in ("SCALARS", "VECTORS"):
            name, width = words[1], 3 if words[0] == "VECTORS" else 1
            i += 1 if words[0] == "VECTORS" else 2  # SCALARS carry a LOOKUP_TABLE line
            values = []
            while len(values) < ncell * width:
                values.extend(float(w) for w in lines[i].split())
                i += 1
            fields[name] = values
            continue
        i += 1
    for key in ("DIMENSIONS", "ORIGIN", "SPACING"):
        if key not in head:
            sys.exit(f"{path}: no {key} line: not a dpisim section VTK file")
    return [int(d) for d in head["DIMENSIONS"]], head["ORIGIN"], head["SPACING"], fields


def rows(path, radius, y_range):
    try:
        dims, origin, spacing, f = read_vtk(path)
    except (ValueError, IndexError, UnboundLocalError) as e:
        sys.exit(f"{path}: not a readable dpisim section VTK file ({e})")
    for name in ("axial_m_s", "tangential_m_s", "fluid"):
        if name not in f:
            sys.exit(f"{path}: no field {name}")
    n = [d - 1 for d in dims]  # cells per axis; the section's normal axis has one
    if n[2] == 1:
        across = 0  # a z plane: the line through the axis runs along x
    elif n[0] == 1:
        across = 2  # an x plane: along z
    else:
        sys.exit(f"{path}: neither an x nor a z section (cells {n[0]} x {n[1]} x {n[2]})")
    out = []
    for j in range(n[1]):
        y = origin[1] + (j + 0.5) * spacing[1]
        if not (y_range[0] <= y <= y_range[1]):
            continue
        cells = []
        for i in range(n[across]):
            r = origin[across] + (i + 0.5) * spacing[across]
            c = i + n[0] * j if across == 0 else n[0] * (j + n[1] * i)
            if abs(r) < radius and f["fluid"][c] > 0:
                cells.append((r, f["axial_m_s"][c], f["tangential_m_s"][c]))
        if not cells:
            continue
        near = min(cells, key=lambda x: abs(x[0]))
        flux_t = sum(a * t * r * r for r, a, t in cells)
        flux_a = sum(a * a * abs(r) for r, a, t in cells)
        swirl = flux_t / (radius * flux_a) if flux_a > 0 else float("nan")
        out.append((y, near[0], near[1], min(a for _, a, _ in cells), max(abs(t) for _, _, t in cells), swirl))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("vtk", type=Path, nargs="+")
    ap.add_argument("--radius-mm", type=float, required=True, help="pipe radius: cells with |r| below it count")
    ap.add_argument("--y-mm", type=float, nargs=2, default=[-1e9, 1e9], help="rows with y in this range")
    ap.add_argument("--summary", action="store_true", help="one line per file: the minimum axial velocity next to the axis and where")
    a = ap.parse_args()
    radius, y_range = a.radius_mm * 1e-3, [v * 1e-3 for v in a.y_mm]
    for path in a.vtk:
        table = rows(path, radius, y_range)
        if not table:
            sys.exit(f"{path}: no fluid cells within {a.radius_mm} mm of the axis in the y range")
        if a.summary:
            y, r, ax, *_ = min(table, key=lambda row: row[2])
            print(f"{path.name}: axial next to the axis min {ax:.3f} m/s at y = {y * 1e3:.2f} mm (r = {r * 1e3:.2f} mm); "
                  f"row minimum {min(row[3] for row in table):.3f} m/s; S at the last row {table[-1][5]:.3f}")
            continue
        print(f"# {path}")
        print("y_mm  r_axis_mm  axial_axis_m_s  axial_min_m_s  tangential_max_m_s  swirl_S")
        for y, r, ax, amin, tmax, s in table:
            print(f"{y * 1e3:6.2f} {r * 1e3:6.2f} {ax:9.3f} {amin:9.3f} {tmax:9.3f} {s:7.3f}")


if __name__ == "__main__":
    main()

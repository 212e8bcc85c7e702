#!/usr/bin/env python3
"""Bed results from a LIGGGHTS dump (columns id type radius mass x y z ... [c_coord]).

Usage: bed.py cup DUMP   (scene A: floor z = 0, cylinder r = 2 mm about the z axis)
       bed.py box DUMP   (scene B: box 6 x 6 x 12 mm, floor z = 0)

Prints one `key value` per line. Definitions (the same as dpisim's `dem::fill::bed_report`
where it has the quantity):
  particles, mass_kg
  h_top_m            highest particle top above the floor, max(z + r) (dpisim fill_height_m)
  h_mean_m           mean fill height = bed volume / cross-section, the bed volume being the volume
                     under the upper envelope of the spheres (the highest sphere surface above each
                     point of the floor, 0 where no sphere covers it), sampled on a square grid of
                     ${GRID} spacing over the cross-section
  phi_top            particle volume / (cross-section x h_top) (dpisim
                     solid_fraction_below_fill_height)
  phi_mean           particle volume / (cross-section x h_mean)
  phi_core           particle volume (exact sphere-slab volumes) in the slab from one largest
                     diameter above the floor to two largest diameters below h_top, / slab volume
                     (dpisim solid_fraction_core); "none" if the bed is too shallow
  coordination       2 x (particle-particle contacts) / particles, contact = centre distance <
                     r_i + r_j (LIGGGHTS compute contact/atom counts the same; its mean is
                     printed as coordination_liggghts when the dump has c_coord)
  wall_contacts_per_particle
  max_overlap_pp_over_d   largest particle-particle overlap / smaller diameter of the pair
                     (dpisim max_overlap_over_diameter)
  max_overlap_wall_over_d largest particle-wall overlap / particle diameter
  mean_overlap_pp_over_d
  outside            particles not wholly inside the container (cup: above its 2 mm rim)
"""

import math
import sys

GRID = {"cup": 10e-6, "box": 20e-6}
CUP_R, CUP_DEPTH = 2e-3, 2e-3
BOX = (6e-3, 6e-3, 12e-3)


def read_dump(path):
    with open(path) as f:
        lines = f.read().splitlines()
    i = lines.index(next(l for l in lines if l.startswith("ITEM: ATOMS")))
    cols = lines[i].split()[2:]
    rows = [list(map(float, l.split())) for l in lines[i + 1:] if l.strip()]
    return [dict(zip(cols, r)) for r in rows]


def slab_volume(z, r, a, b):
    lo, hi = max(a - z, -r), min(b - z, r)
    if hi <= lo:
        return 0.0
    f = lambda t: r * r * t - t ** 3 / 3.0
    return math.pi * (f(hi) - f(lo))


def inside_section(kind, x, y):
    if kind == "cup":
        return x * x + y * y < CUP_R * CUP_R
    return 0.0 <= x <= BOX[0] and 0.0 <= y <= BOX[1]


def main():
    kind, path = sys.argv[1], sys.argv[2]
    atoms = read_dump(path)
    n = len(atoms)
    X = [(a["x"], a["y"], a["z"]) for a in atoms]
    R = [a["radius"] for a in atoms]
    area = math.pi * CUP_R ** 2 if kind == "cup" else BOX[0] * BOX[1]
    vol = sum(4.0 / 3.0 * math.pi * r ** 3 for r in R)
    rmax = max(R)
    dmax = 2 * rmax
    h_top = max(p[2] + r for p, r in zip(X, R))

    # Upper envelope on a grid of cell centres inside the cross-section.
    h = GRID[kind]
    if kind == "cup":
        x0, y0, nx, ny = -CUP_R, -CUP_R, int(2 * CUP_R / h), int(2 * CUP_R / h)
    else:
        x0, y0, nx, ny = 0.0, 0.0, int(BOX[0] / h), int(BOX[1] / h)
    env = {}
    for (x, y, z), r in zip(X, R):
        i0, i1 = max(0, int((x - r - x0) / h)), min(nx - 1, int((x + r - x0) / h))
        j0, j1 = max(0, int((y - r - y0) / h)), min(ny - 1, int((y + r - y0) / h))
        for i in range(i0, i1 + 1):
            cx = x0 + (i + 0.5) * h
            for j in range(j0, j1 + 1):
                cy = y0 + (j + 0.5) * h
                q = r * r - (cx - x) ** 2 - (cy - y) ** 2
                if q > 0.0:
                    top = z + math.sqrt(q)
                    if top > env.get((i, j), 0.0):
                        env[(i, j)] = top
    cells = [(i, j) for i in range(nx) for j in range(ny)
             if inside_section(kind, x0 + (i + 0.5) * h, y0 + (j + 0.5) * h)]
    h_mean = sum(env.get(c, 0.0) for c in cells) / len(cells)

    a, b = dmax, h_top - 2 * dmax
    phi_core = (sum(slab_volume(p[2], r, a, b) for p, r in zip(X, R)) / (area * (b - a))
                if b > a else None)

    # Particle-particle contacts by a cell list.
    cell = 2 * rmax
    grid = {}
    for k, p in enumerate(X):
        grid.setdefault(tuple(int(math.floor(c / cell)) for c in p), []).append(k)
    npp, max_pp, sum_pp = 0, 0.0, 0.0
    for (ci, cj, ck), members in grid.items():
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                for dk in (-1, 0, 1):
                    other = grid.get((ci + di, cj + dj, ck + dk))
                    if not other:
                        continue
                    for p in members:
                        for q in other:
                            if q <= p:
                                continue
                            d2 = sum((X[p][m] - X[q][m]) ** 2 for m in range(3))
                            reach = R[p] + R[q]
                            if d2 < reach * reach:
                                ov = reach - math.sqrt(d2)
                                npp += 1
                                rel = ov / (2 * min(R[p], R[q]))
                                sum_pp += rel
                                max_pp = max(max_pp, rel)

    # Particle-wall contacts.
    nw, max_w, outside = 0, 0.0, 0
    for (x, y, z), r in zip(X, R):
        overl = [r - z]
        if kind == "cup":
            overl.append(math.hypot(x, y) + r - CUP_R)
            if z + r > CUP_DEPTH or math.hypot(x, y) + r > CUP_R * (1 + 1e-3):
                outside += 1
        else:
            overl += [r - x, x + r - BOX[0], r - y, y + r - BOX[1], z + r - BOX[2]]
            if not (0 < x < BOX[0] and 0 < y < BOX[1] and 0 < z < BOX[2]):
                outside += 1
        for ov in overl:
            if ov > 0:
                nw += 1
                max_w = max(max_w, ov / (2 * r))

    out = [
        ("particles", n),
        ("mass_kg", f"{sum(a['mass'] for a in atoms):.6e}"),
        ("h_top_m", f"{h_top:.6e}"),
        ("h_mean_m", f"{h_mean:.6e}"),
        ("phi_top", f"{vol / (area * h_top):.4f}"),
        ("phi_mean", f"{vol / (area * h_mean):.4f}"),
        ("phi_core", "none" if phi_core is None else f"{phi_core:.4f}"),
        ("coordination", f"{2 * npp / n:.4f}"),
        ("wall_contacts_per_particle", f"{nw / n:.4f}"),
        ("max_overlap_pp_over_d", f"{max_pp:.3e}"),
        ("max_overlap_wall_over_d", f"{max_w:.3e}"),
        ("mean_overlap_pp_over_d", f"{(sum_pp / npp if npp else 0.0):.3e}"),
        ("outside", outside),
    ]
    if "c_coord" in atoms[0]:
        out.append(("coordination_liggghts", f"{sum(a['c_coord'] for a in atoms) / n:.4f}"))
    for k, v in out:
        print(k, v)


if __name__ == "__main__":
    main()

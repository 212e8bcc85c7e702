#!/usr/bin/env python3
"""Back-flow in the vortex core at the pipe exit, over every section time of a run: for each
sections/t<ms>ms_plane_{x,z}.vtk pair, the flow rate of the series.csv row nearest in time, and
on both mid-planes (x / z) the axial velocity next to the axis at an upstream row and in the
pipe's last row before the exit, the swirl number there (`pipe_swirl.rows`), and the lowest y
from which the axis flows backwards all the way to the exit ("-" when the last row flows
forwards). A last line counts the sections from --from-ms on whose last row is negative on both
planes.

    python3 viz/backflow_scan.py OUT --radius-mm 3.875 --exit-y-mm 50 --upstream-y-mm 41 [--from-ms 30] [--every 5]

The test rig's defaults: pipe radius 3.875 mm, exit (the plenum's start) at y = 50 mm. No
dependencies beyond the standard library.
"""
import argparse
import csv
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import pipe_swirl  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path, help="the run's output folder (series.csv, sections/)")
    ap.add_argument("--radius-mm", type=float, default=3.875)
    ap.add_argument("--exit-y-mm", type=float, default=50.0, help="y of the pipe exit: the last row is the one below it")
    ap.add_argument("--upstream-y-mm", type=float, default=41.0)
    ap.add_argument("--from-ms", type=float, default=0.0, help="count the sections from this time on")
    ap.add_argument("--every", type=int, default=1, help="print every n-th section time")
    a = ap.parse_args()
    try:
        series = list(csv.DictReader(open(a.out / "series.csv")))
    except OSError as e:
        sys.exit(f"{a.out / 'series.csv'}: cannot read: {e.strerror}")
    times = sorted({p.name[1:].split("ms_")[0] for p in (a.out / "sections").glob("t*ms_plane_x.vtk")}, key=float)
    if not times:
        sys.exit(f"{a.out / 'sections'}: no t<ms>ms_plane_x.vtk sections")
    radius, y_exit, y_up = a.radius_mm * 1e-3, a.exit_y_mm * 1e-3, a.upstream_y_mm * 1e-3
    counted = negative = 0
    for n, t in enumerate(times):
        planes = []
        for plane in "xz":
            tab = pipe_swirl.rows(a.out / "sections" / f"t{t}ms_plane_{plane}.vtk", radius, [y_up - 1e-3, y_exit])
            inside = [r for r in tab if r[0] < y_exit]
            if not inside:
                sys.exit(f"t = {t} ms, plane {plane}: no pipe rows between y = {a.upstream_y_mm - 1} and {a.exit_y_mm} mm")
            upstream = min(inside, key=lambda r: abs(r[0] - y_up))
            last = inside[-1]
            back_from = None
            for r in reversed(inside):
                if r[2] >= 0:
                    break
                back_from = r[0]
            planes.append((upstream[2], last[2], last[5], back_from))
        if float(t) >= a.from_ms:
            counted += 1
            negative += all(p[1] < 0 for p in planes)
        if n % a.every:
            continue
        q = min(series, key=lambda r: abs(float(r["time_s"]) - float(t) * 1e-3))["flow_rate_lpm"]
        both = lambda i, fmt: "/".join(fmt.format(p[i]) for p in planes)
        back = "/".join(f"{p[3] * 1e3:.2f}" if p[3] is not None else "-" for p in planes)
        print(
            f"t {float(t):7.1f} ms  Q {float(q):6.2f} L/min  axis at y {a.upstream_y_mm:g} mm {both(0, '{:+.2f}')}"
            f"  last row {both(1, '{:+.2f}')} m/s  S {both(2, '{:.2f}')}  back-flow from y {back} mm"
        )
    print(f"{negative} of {counted} sections from {a.from_ms:g} ms on flow backwards on the axis in the pipe's last row on both planes")


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""The cost of streaming: one DEM scene with every sink off, then on, interleaved.

    python3 viz/stream_cost.py [--dpisim target/release/dpisim] [--pairs 3] [--bed BED.csv]

Scene: the settled 10 mg bed of cases/dem_fill_cup.toml (528 carriers; made first with
`dpisim run cases/dem_fill_cup.toml` unless --bed gives one), held for 20 ms of DEM, a frame
every 0.1 ms (201 frames), each frame with a particle cloud (stream.particle_rate_hz = 10000,
output.rerun.particle_interval_s = 1e-4). "On" enables, in the same run:

  zenoh (its own keys and the rmw_zenoh layout), ROS 2 over DDS (loopback participant, domain
  --domain), the MCAP recording and the rerun recording (device mesh at 0.5 mm included).

No subscriber is attached: this is what a run pays for publishing and recording at all. Prints a
Markdown table per run and the medians; the figures come from summary.json (DEM throughput,
wall time, the solver's publish stage, frames sent and dropped per sink).
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CASE = os.path.join(ROOT, "cases", "dem_fill_cup.toml")


def run(dpisim, out, sets):
    args = [dpisim, "run", CASE, "--out", out]
    for s in sets:
        args += ["--set", s]
    started = time.monotonic()
    p = subprocess.run(args, capture_output=True, text=True)
    wall = time.monotonic() - started
    if p.returncode != 0:
        sys.exit(f"dpisim run failed ({p.returncode}): {' '.join(args)}\n{p.stderr}")
    with open(os.path.join(out, "summary.json")) as f:
        return json.load(f), wall


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dpisim", default=os.path.join(ROOT, "target", "release", "dpisim"))
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--bed", help="a settled bed.csv of cases/dem_fill_cup.toml (made if absent)")
    ap.add_argument("--domain", type=int, default=91, help="ROS 2 domain id of the 'on' runs")
    args = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="dpisim_stream_cost_")
    bed = args.bed
    if bed is None:
        run(args.dpisim, os.path.join(tmp, "fill"), [])
        bed = os.path.join(tmp, "fill", "bed.csv")
    common = [
        "carriers.initial=bed_file", f"carriers.bed_file={bed}", "case.end_time_s=0.02",
        "output.interval_s=0.0001", "stream.particle_rate_hz=10000",
    ]
    on = [
        "stream.zenoh.enabled=true",
        "stream.ros2.enabled=true", f"stream.ros2.domain_id={args.domain}", "stream.ros2.loopback_only=true",
        "output.mcap.enabled=true",
        "output.rerun.enabled=true", "output.rerun.particle_interval_s=0.0001",
    ]
    rows = {"off": [], "on": []}
    for k in range(args.pairs):
        for mode, sets in (("off", common), ("on", common + on)):
            load = os.getloadavg()[0]
            s, wall = run(args.dpisim, os.path.join(tmp, f"{mode}{k}"), sets)
            rows[mode].append((s, wall, load))
    print("| run | load (1 min) | process wall s | DEM particle-steps/s | solver publish stage s | frames sent / dropped per sink |")
    print("|---|---|---|---|---|---|")
    for mode in ("off", "on"):
        for k, (s, wall, load) in enumerate(rows[mode]):
            sinks = sorted({key[len("stream_"):-len("_frames_sent")] for key in s
                            if key.startswith("stream_") and key.endswith("_frames_sent") and "particle" not in key and key != "stream_frames_sent"})
            per = ", ".join(f"{n} {s[f'stream_{n}_frames_sent']}/{s.get(f'stream_{n}_frames_dropped', 0)}" for n in sinks) or "-"
            print(f"| {mode} {k + 1} | {load:.1f} | {wall:.2f} | {s['dem_run_particle_steps_per_second']:.3g} | {s.get('stage_publish_wall_time_s', 0.0):.4f} | {per} |")
    for mode in ("off", "on"):
        med = statistics.median(s["dem_run_particle_steps_per_second"] for s, _, _ in rows[mode])
        wall = statistics.median(w for _, w, _ in rows[mode])
        print(f"median {mode}: {med:.3g} DEM particle-steps/s, process wall {wall:.2f} s")
    with open(os.path.join(tmp, "on0", "series.csv")) as f:
        frames = sum(1 for _ in f) - 1
    print(f"frames offered per run: {frames}; particles per cloud: {rows['on'][0][0].get('final_particles')}")


if __name__ == "__main__":
    main()

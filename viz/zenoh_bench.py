#!/usr/bin/env python3
"""A test bench on zenoh for a dpisim run with a live input (drive.profile.kind = "live"):
publishes a profile CSV as time-stamped samples in real time, can inject faults and steer the
run through its control queryable, and records the run's events, status and control replies.

    pip install eclipse-zenoh==1.10.2
    python3 viz/zenoh_bench.py --listen tcp/127.0.0.1:7447 --run lumped_live_input \
        --csv profile.csv --out bench.jsonl &
    dpisim run cases/lumped_live_input.toml --set stream.zenoh.enabled=true \
        --set 'stream.zenoh.listen=[]' --set 'stream.zenoh.connect=["tcp/127.0.0.1:7447"]'

Sample payload (src/io/live/zenoh.rs): CDR little endian, 00 01 00 00, f64 time_s, f64 value
(flow rate L/min or pressure drop Pa, as the CSV's second column: flow_rate_lpm,
pressure_drop_pa; pressure_drop_kpa is sent in Pa). Key: --key, else
dpisim/<run>/input/<flow_rate|pressure_drop>.

Faults and control, each at a profile time T (applied once the last sample stamped <= T is out):
  --inject nan@T | negative@T | backwards@T | malformed@T   a bad sample after that sample
  --stop-after-s T                                          go silent after T (session stays open)
  --control pause@T | resume@T | stop@T | status@T | sleep=S@T   a query on dpisim/<run>/control
With --out, every record is a JSON line: {"key", "value"} for events and status samples,
{"control": CMD, "ok": bool, "reply": ...} for control replies, {"published": n} at the end.
The bench exits after the run's run_finished event (or --timeout).
"""

import argparse
import csv
import json
import math
import struct
import sys
import threading
import time

import zenoh

CDR_LE = b"\x00\x01\x00\x00"


def sample(t: float, v: float) -> bytes:
    return CDR_LE + struct.pack("<dd", t, v)


def read_profile(path: str):
    with open(path, newline="") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].startswith("#")]
    header = [h.strip() for h in rows[0]]
    scale = {"flow_rate_lpm": 1.0, "pressure_drop_pa": 1.0, "pressure_drop_kpa": 1000.0}[header[1]]
    topic = "flow_rate" if header[1] == "flow_rate_lpm" else "pressure_drop"
    return topic, [(float(r[0]), float(r[1]) * scale) for r in rows[1:]]


def at_times(specs):
    """'name@T' -> [(T, name)], in the order given."""
    out = []
    for s in specs:
        name, _, t = s.rpartition("@")
        out.append((float(t), name))
    return out


def decode_status(b: bytes) -> dict:
    names = ["sim_time_s", "step", "wall_time_s", "real_time_factor", "input_lag_s", "input_wall_lag_s"]
    n = (len(b) - 4) // 8
    values = struct.unpack_from("<dQdd" + "d" * (n - 4), b, 4)
    return dict(zip(names, values))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--run", required=True, help="the run name (stream.run_name, else case.name)")
    ap.add_argument("--csv", required=True, help="profile CSV: time_s,<flow_rate_lpm|pressure_drop_pa|pressure_drop_kpa>")
    ap.add_argument("--key", help="input key (default dpisim/<run>/input/<quantity>)")
    ap.add_argument("--speed", type=float, default=1.0, help="profile seconds per wall second")
    ap.add_argument("--wait-subscriber", type=float, default=30.0, help="seconds to wait for the run to subscribe (0: do not wait)")
    ap.add_argument("--inject", nargs="*", default=[])
    ap.add_argument("--control", nargs="*", default=[])
    ap.add_argument("--stop-after-s", type=float)
    ap.add_argument("--out")
    ap.add_argument("--ready", help="touch this file once the session is open")
    ap.add_argument("--timeout", type=float, default=60.0)
    args = ap.parse_args()

    topic, rows = read_profile(args.csv)
    key = args.key or f"dpisim/{args.run}/input/{topic}"
    injections = at_times(args.inject)
    controls = at_times(args.control)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")

    records, lock = [], threading.Lock()
    finished = threading.Event()

    def record(r):
        with lock:
            records.append(r)

    def on_event(s):
        b = s.payload.to_bytes()
        (n,) = struct.unpack_from("<I", b, 4)
        value = json.loads(b[8:8 + n - 1].decode())
        record({"key": str(s.key_expr), "value": value})
        if value.get("event") == "run_finished":
            finished.set()

    def on_status(s):
        record({"key": str(s.key_expr), "value": decode_status(s.payload.to_bytes())})

    def control(session, cmd):
        if cmd.startswith("sleep="):
            time.sleep(float(cmd[len("sleep="):]))
            return
        for reply in session.get(f"dpisim/{args.run}/control", payload=cmd, timeout=5.0):
            if reply.ok is not None:
                record({"control": cmd, "ok": True, "reply": json.loads(reply.ok.payload.to_string())})
            else:
                record({"control": cmd, "ok": False, "reply": reply.err.payload.to_string()})

    published = 0
    with zenoh.open(conf) as session:
        session.declare_subscriber(f"dpisim/{args.run}/events", on_event)
        session.declare_subscriber(f"dpisim/{args.run}/status", on_status)
        pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        if args.ready:
            open(args.ready, "w").close()
        deadline = time.monotonic() + args.wait_subscriber
        while args.wait_subscriber > 0 and not pub.matching_status.matching:
            if time.monotonic() > deadline:
                print(f"no subscriber on {key} within {args.wait_subscriber} s", file=sys.stderr)
                return 2
            time.sleep(0.01)
        start = time.monotonic()
        for i, (t, v) in enumerate(rows):
            if args.stop_after_s is not None and t > args.stop_after_s:
                break
            wait = start + t / args.speed - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            pub.put(sample(t, v))
            published += 1
            t_next = rows[i + 1][0] if i + 1 < len(rows) else math.inf
            for (at, kind) in [x for x in injections if t <= x[0] < t_next]:
                dt = (t_next - t) if t_next < math.inf else 1e-3
                bad = {"nan": sample(t + 0.5 * dt, math.nan), "negative": sample(t + 0.5 * dt, -1.0),
                       "backwards": sample(t - 0.5 * dt, v), "malformed": CDR_LE + struct.pack("<d", t)}[kind]
                pub.put(bad)
            for (at, cmd) in [x for x in controls if t <= x[0] < t_next]:
                control(session, cmd)
        record({"published": published})
        finished.wait(args.timeout)

    if args.out:
        with lock, open(args.out, "w") as f:
            for r in records:
                f.write(json.dumps(r) + "\n")
    return 0 if finished.is_set() else 3


if __name__ == "__main__":
    sys.exit(main())

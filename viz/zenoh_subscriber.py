#!/usr/bin/env python3
"""Watch a dpisim run live over zenoh (or record what it publishes) — the payload layouts of
src/io/sinks/zenoh.rs and src/io/sinks/cdr.rs decoded in plain Python.

    pip install eclipse-zenoh==1.10.2
    # dpisim listens on loopback; connect to it:
    dpisim run cases/lumped_60lpm_0.3s.toml --set stream.zenoh.enabled=true \
        --set 'stream.zenoh.listen=["tcp/127.0.0.1:7447"]'
    python3 viz/zenoh_subscriber.py --connect tcp/127.0.0.1:7447
    # or let this script listen and dpisim connect (nothing is missed at the start of the run):
    python3 viz/zenoh_subscriber.py --listen tcp/127.0.0.1:7447 &
    dpisim run CASE --set stream.zenoh.enabled=true --set 'stream.zenoh.connect=["tcp/127.0.0.1:7447"]'

Keys (under dpisim/<run>/), every payload CDR little endian after the header 00 01 00 00:
  pressure_drop, flow_rate, inhaled_volume   std_msgs/Float64 (Pa, m^3/s, m^3)
  outlet/mass_flow, outlet/emitted_mass      std_msgs/Float64 (kg/s, kg; scenes with particles)
  status                                     f64 sim_time_s, u64 step, f64 wall_time_s, f64 real_time_factor
                                             (+ f64 input_lag_s, f64 input_wall_lag_s with a live input)
  input/flow_rate, input/pressure_drop       a live-input sample: f64 time_s, f64 value (dpisim feed)
  events                                     std_msgs/String with a JSON object {"event": ..., "time_s": ...}
  state/particles                            sensor_msgs/PointCloud2 (x y z vx vy vz diameter speed id)
Every sample's attachment: u64 step, f64 time_s (little endian), the frame it belongs to.

The session is a zenoh peer with multicast and gossip scouting off: it talks only to the
endpoints given here. With --out, every sample received is written, decoded, as one JSON object
per line: {"key", "step", "time_s", "value", "received_s"} (received_s: this process's monotonic
clock at arrival, s).
"""

import argparse
import json
import struct
import sys
import threading
import time

import zenoh

CDR_LE = b"\x00\x01\x00\x00"


class Cdr:
    """A little-endian CDR reader; alignment is relative to the end of the 4-byte header."""

    def __init__(self, payload: bytes):
        if payload[:4] != CDR_LE:
            raise ValueError(f"not a little-endian CDR payload: header {payload[:4].hex()}")
        self.b = payload
        self.at = 4

    def _take(self, fmt: str, size: int):
        self.at += (-(self.at - 4)) % size  # align
        (v,) = struct.unpack_from("<" + fmt, self.b, self.at)
        self.at += size
        return v

    def u8(self): return self._take("B", 1)
    def i32(self): return self._take("i", 4)
    def u32(self): return self._take("I", 4)
    def u64(self): return self._take("Q", 8)
    def f64(self): return self._take("d", 8)

    def string(self) -> str:
        n = self.u32()  # counts the terminating NUL
        s = self.b[self.at:self.at + n - 1].decode("utf-8")
        self.at += n
        return s

    def bytes(self) -> bytes:
        n = self.u32()
        s = self.b[self.at:self.at + n]
        self.at += n
        return s


def float64(payload: bytes) -> float:
    return Cdr(payload).f64()


def string(payload: bytes) -> str:
    return Cdr(payload).string()


def status(payload: bytes) -> dict:
    r = Cdr(payload)
    s = {"sim_time_s": r.f64(), "step": r.u64(), "wall_time_s": r.f64(), "real_time_factor": r.f64()}
    if len(payload) >= 52:  # a run with a live input appends its lag
        s.update(input_lag_s=r.f64(), input_wall_lag_s=r.f64())
    return s


def input_sample(payload: bytes) -> dict:
    """A live-input sample (dpisim feed, src/io/live/zenoh.rs): f64 time_s, f64 value."""
    r = Cdr(payload)
    return {"time_s": r.f64(), "value": r.f64()}


# sensor_msgs/PointField datatypes -> struct codes
POINT_FIELD = {1: "b", 2: "B", 3: "h", 4: "H", 5: "i", 6: "I", 7: "f", 8: "d"}


def point_cloud2(payload: bytes) -> dict:
    """A PointCloud2 decoded from its own field table (nothing about dpisim's layout assumed)."""
    r = Cdr(payload)
    stamp = r.i32() + r.u32() * 1e-9
    frame_id = r.string()
    height, width = r.u32(), r.u32()
    fields = []
    for _ in range(r.u32()):
        fields.append({"name": r.string(), "offset": r.u32(), "datatype": r.u8(), "count": r.u32()})
    is_bigendian = r.u8()
    point_step, row_step = r.u32(), r.u32()
    data = r.bytes()
    is_dense = r.u8()
    order = ">" if is_bigendian else "<"
    points = []
    for i in range(height * width):
        base = i * point_step
        points.append({f["name"]: struct.unpack_from(order + POINT_FIELD[f["datatype"]], data, base + f["offset"])[0]
                       for f in fields})
    return {"stamp_s": stamp, "frame_id": frame_id, "height": height, "width": width, "fields": fields,
            "point_step": point_step, "row_step": row_step, "is_dense": bool(is_dense), "points": points}


DECODERS = {
    "pressure_drop": float64,
    "flow_rate": float64,
    "inhaled_volume": float64,
    "outlet/mass_flow": float64,
    "outlet/emitted_mass": float64,
    "status": status,
    "events": lambda p: json.loads(string(p)),
    "state/particles": point_cloud2,
    "input/flow_rate": input_sample,
    "input/pressure_drop": input_sample,
}


def frame_of(attachment) -> tuple:
    """(step, time_s) from a sample's attachment, or (None, None) without one."""
    if attachment is None:
        return None, None
    step, time_s = struct.unpack("<Qd", attachment.to_bytes())
    return step, time_s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", action="append", default=[], help="endpoint to connect to, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--listen", action="append", default=[], help="endpoint to listen on, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--run", default="*", help="run name (stream.run_name, else case.name); default: any run")
    ap.add_argument("--out", help="write every decoded sample to this file, one JSON object per line")
    ap.add_argument("--ready", help="touch this file once subscribed")
    ap.add_argument("--until-finished", action="store_true", help="exit after the run_finished event")
    ap.add_argument("--timeout", type=float, default=0.0, help="exit after this many seconds (0: never)")
    ap.add_argument("--count", type=int, default=0, help="exit after this many samples (0: no limit)")
    ap.add_argument("--raw", action="store_true", help="decode only events; record other payloads by size (throughput runs)")
    ap.add_argument("--quiet", action="store_true", help="print nothing per sample")
    ap.add_argument("--late-step", type=int, default=0,
                    help="subscribe to the run's keys only once a status of this step has arrived (a subscriber attaching mid-run)")
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")

    prefix = f"dpisim/{args.run}/"
    received = []
    lock = threading.Lock()
    finished = threading.Event()

    def on_sample(sample):
        key = str(sample.key_expr)
        topic = key.split("/", 2)[2] if key.count("/") >= 2 else key
        decode = DECODERS.get(topic)
        if decode is None:
            return
        step, time_s = frame_of(sample.attachment)
        payload = sample.payload.to_bytes()
        value = {"bytes": len(payload)} if args.raw and topic != "events" else decode(payload)
        with lock:
            received.append({"key": key, "step": step, "time_s": time_s, "value": value,
                             "received_s": time.monotonic()})
            if args.count and len(received) >= args.count:
                finished.set()
        if not args.quiet:
            shown = f"{len(value['points'])} points" if topic == "state/particles" and not args.raw else value
            print(f"{key} step {step} t {time_s}: {shown}", flush=True)
        if topic == "events" and value.get("event") == "run_finished":
            finished.set()

    with zenoh.open(conf) as session:
        deadline = time.monotonic() + args.timeout if args.timeout > 0 else None
        waiter = None
        if args.late_step > 0:
            due = threading.Event()
            waiter = session.declare_subscriber(prefix + "status", lambda s: frame_of(s.attachment)[0] >= args.late_step and due.set())
            if args.ready:
                open(args.ready, "w").close()
            while not due.wait(0.05):
                if deadline is not None and time.monotonic() > deadline:
                    return 4
        sub = session.declare_subscriber(prefix + "**", on_sample)
        if waiter is not None:
            waiter.undeclare()
        elif args.ready:
            open(args.ready, "w").close()
        try:
            while not ((args.until_finished or args.count) and finished.is_set()):
                if deadline is not None and time.monotonic() > deadline:
                    break
                finished.wait(0.05)
        except KeyboardInterrupt:
            pass
        sub.undeclare()

    if args.out:
        with lock, open(args.out, "w") as f:
            for r in received:
                f.write(json.dumps(r) + "\n")
    return 0 if (finished.is_set() or not (args.until_finished or args.count)) else 3


if __name__ == "__main__":
    sys.exit(main())

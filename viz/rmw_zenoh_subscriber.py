#!/usr/bin/env python3
"""Receive a dpisim run on the rmw_zenoh key layout, as a ROS 2 node on rmw_zenoh would see it,
without ROS: keys <domain>/dpisim/<topic>/<DDS type>/<RIHS01 hash>, CDR payloads, and the
rmw_zenoh attachment (zenoh-ext: int64 sequence_number, int64 source_timestamp, 16-byte gid)
decoded with the zenoh.ext deserializer; the liveliness tokens under @ros2_lv/<domain>/.

    pip install eclipse-zenoh==1.10.2
    python3 viz/rmw_zenoh_subscriber.py --listen tcp/127.0.0.1:7447 &
    dpisim run cases/lumped_60lpm_0.3s.toml --set stream.zenoh.enabled=true \
        --set 'stream.zenoh.listen=[]' --set 'stream.zenoh.connect=["tcp/127.0.0.1:7447"]'

With --out, one JSON object per line: {"key", "type", "value", "sequence_number",
"source_timestamp_ns", "gid"} per sample, {"token", "kind"} per liveliness change. Exits after
the run_finished event (on dpisim/events) or --timeout.
"""

import argparse
import json
import struct
import sys
import threading

import zenoh
import zenoh.ext as zext


def decode(type_name: str, b: bytes):
    assert b[:4] == b"\x00\x01\x00\x00", b[:4].hex()
    if type_name == "std_msgs::msg::dds_::Float64_":
        return struct.unpack_from("<d", b, 4)[0]
    if type_name == "std_msgs::msg::dds_::String_":
        (n,) = struct.unpack_from("<I", b, 4)
        return b[8:8 + n - 1].decode()
    if type_name == "sensor_msgs::msg::dds_::PointCloud2_":
        return {"bytes": len(b)}
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--out")
    ap.add_argument("--ready")
    ap.add_argument("--timeout", type=float, default=60.0)
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    records, lock, finished = [], threading.Lock(), threading.Event()

    def on_sample(s):
        key = str(s.key_expr)
        type_name = key.split("/")[-2]
        value = decode(type_name, s.payload.to_bytes())
        seq, stamp, gid = zext.z_deserialize(tuple[zext.Int64, zext.Int64, list[zext.UInt8]], s.attachment)
        with lock:
            records.append({"key": key, "type": type_name, "value": value, "sequence_number": seq,
                            "source_timestamp_ns": stamp, "gid": bytes(gid).hex(),
                            "attachment_len": len(s.attachment.to_bytes())})
        if type_name == "std_msgs::msg::dds_::String_" and json.loads(value).get("event") == "run_finished":
            finished.set()

    def on_token(s):
        with lock:
            records.append({"token": str(s.key_expr), "kind": str(s.kind)})

    with zenoh.open(conf) as session:
        session.declare_subscriber(f"{args.domain}/dpisim/**", on_sample)
        session.liveliness().declare_subscriber(f"@ros2_lv/{args.domain}/**", on_token, history=True)
        if args.ready:
            open(args.ready, "w").close()
        finished.wait(args.timeout)
    if args.out:
        with lock, open(args.out, "w") as f:
            for r in records:
                f.write(json.dumps(r) + "\n")
    return 0 if finished.is_set() else 3


if __name__ == "__main__":
    sys.exit(main())

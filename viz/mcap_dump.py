#!/usr/bin/env python3
"""Read a dpisim MCAP recording (run.mcap) with the standard Python MCAP packages and print it
decoded, as one JSON object — nothing of dpisim's own code is used: the CDR payloads are decoded
by mcap-ros2-support from the ros2msg schemas stored in the file.

    pip install mcap==1.6.0 mcap-ros2-support==0.6.0
    python3 viz/mcap_dump.py out/dem_restitution_drop/run.mcap [--out dump.json]

Output: {"profile", "library", "metadata": {name: {...}}, "schemas": {name: {"encoding", "text"}},
"channels": {topic: {"schema", "message_encoding", "count", "summary_count"}},
"messages": {topic: [{"log_time", "publish_time", "sequence", "value"}]}} where value is the
decoded message: a number (std_msgs/Float64), a string (std_msgs/String), a dict
(dpisim_msgs/Status), or for a PointCloud2 {"stamp_s", "frame_id", "fields", "points"} with each
point decoded from the cloud's own field table.
"""

import argparse
import json
import struct
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

# sensor_msgs/PointField datatypes -> struct codes
POINT_FIELD = {1: "b", 2: "B", 3: "h", 4: "H", 5: "i", 6: "I", 7: "f", 8: "d"}


def value_of(schema_name: str, msg):
    if schema_name in ("std_msgs/msg/Float64", "std_msgs/msg/String"):
        return msg.data
    if schema_name == "sensor_msgs/msg/PointCloud2":
        order = ">" if msg.is_bigendian else "<"
        data = bytes(msg.data)
        points = []
        for i in range(msg.height * msg.width):
            base = i * msg.point_step
            points.append({f.name: struct.unpack_from(order + POINT_FIELD[f.datatype], data, base + f.offset)[0]
                           for f in msg.fields})
        return {"stamp_s": msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, "frame_id": msg.header.frame_id,
                "height": msg.height, "width": msg.width, "point_step": msg.point_step,
                "fields": [{"name": f.name, "offset": f.offset, "datatype": f.datatype, "count": f.count} for f in msg.fields],
                "points": points}
    # Any other message (dpisim_msgs/msg/Status): its fields by name.
    return {k: getattr(msg, k) for k in msg.__slots__} if hasattr(msg, "__slots__") else dict(vars(msg))


def dump(path: str) -> dict:
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        out = {"profile": header.profile, "library": header.library, "metadata": {}, "schemas": {}, "channels": {},
               "messages": {}}
        for m in reader.iter_metadata():
            out["metadata"][m.name] = dict(m.metadata)
        for s in summary.schemas.values():
            out["schemas"][s.name] = {"encoding": s.encoding, "text": s.data.decode("utf-8")}
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        for c in summary.channels.values():
            out["channels"][c.topic] = {"schema": summary.schemas[c.schema_id].name, "message_encoding": c.message_encoding,
                                        "count": 0, "summary_count": counts.get(c.id, 0)}
            out["messages"][c.topic] = []
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            out["channels"][channel.topic]["count"] += 1
            out["messages"][channel.topic].append({"log_time": message.log_time, "publish_time": message.publish_time,
                                                   "sequence": message.sequence, "value": value_of(schema.name, decoded)})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mcap", help="the recording, e.g. out/<case>/run.mcap")
    ap.add_argument("--out", help="write the JSON here instead of stdout")
    args = ap.parse_args()
    text = json.dumps(dump(args.mcap))
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""A ROS 2 peer for dpisim over DDS, in plain Python with Eclipse Cyclone DDS (no ROS install):
it subscribes to the topics of src/io/sinks/ros2.rs, publishes live-input samples, or calls the
run's control services.

    pip install cyclonedds==11.0.1
    # watch a run (domain 0, loopback only), print every sample decoded:
    python3 viz/ros2_peer.py listen &
    dpisim run cases/lumped_60lpm_0.3s.toml --set stream.ros2.enabled=true
    # feed flow-rate samples [time_s, L/min] to a run that reads /dpisim/input/flow_rate:
    python3 viz/ros2_peer.py publish --samples '[[0.0, 0.0], [0.1, 30.0], [0.2, 60.0]]'
    # pause a running run, ask its status, stop it (every output written):
    python3 viz/ros2_peer.py call --commands pause,status,stop

Topics (ROS 2 names; on DDS `rt/<name>`, types `<pkg>::msg::dds_::<Type>_`, CDR little endian):
  /dpisim/pressure_drop, /dpisim/flow_rate, /dpisim/inhaled_volume   std_msgs/Float64 (Pa, m^3/s, m^3)
  /dpisim/outlet_mass_flow, /dpisim/emitted_mass                      std_msgs/Float64 (kg/s, kg; scenes with particles)
  /dpisim/particles   sensor_msgs/PointCloud2 (x y z vx vy vz diameter speed as FLOAT32, id UINT32)
  /dpisim/events      std_msgs/String holding a JSON object {"event": ..., "time_s": ...}
                      (reliable, transient local: a late subscriber still gets the past events)
  /dpisim/input/flow_rate   std_msgs/Float64MultiArray, data = [time_s, value] (what `publish` sends)

Services (std_srvs/srv/Trigger; on DDS `rq/<name>Request` and `rr/<name>Reply`, types
`std_srvs::srv::dds_::Trigger_Request_` / `Trigger_Response_`, the rmw_cyclonedds mapping: a
16-byte header before the message, the client's u64 id and an i64 sequence number, echoed in the
reply):
  /dpisim/pause, /dpisim/resume, /dpisim/stop, /dpisim/status   reply success (the command was
                      accepted) and message (the status JSON of the zenoh control query, or why not)
`call --out FILE` writes one JSON object per reply: {"service", "success", "message", "status"}
(status: the message parsed, or null); --gap seconds between calls.

The DDS types are "final" (XCDR1, what RustDDS speaks). The participant is restricted to the
loopback interface with multicast off and 127.0.0.1 as its only peer (a CYCLONEDDS_URI set by
this script; --any-network drops the restriction). `listen --out FILE` writes one JSON object per
sample received: {"topic", "value", "source_timestamp_ns"}; it exits 0 after `run_finished`, 3 on
--timeout. `--ready FILE` is created once the data readers (or the writer) exist; `listen` creates
its events reader only once every data reader has matched a writer (see the handshake below).
"""

import argparse
import json
import os
import struct
import sys
import time
from dataclasses import dataclass

# The configuration must be in place before cyclonedds loads its C library.
LOOPBACK_CONFIG = """<CycloneDDS><Domain Id="any"><General>
  <Interfaces><NetworkInterface name="lo"/></Interfaces><AllowMulticast>false</AllowMulticast>
</General><Discovery>
  <ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>20</MaxAutoParticipantIndex>
  <Peers><Peer Address="127.0.0.1"/></Peers>
</Discovery></Domain></CycloneDDS>"""


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("mode", choices=["listen", "publish", "call"])
    p.add_argument("--domain", type=int, default=0, help="DDS domain id (default 0)")
    p.add_argument("--any-network", action="store_true", help="do not restrict DDS to the loopback interface")
    p.add_argument("--timeout", type=float, default=60.0, help="give up after this many seconds")
    p.add_argument("--ready", help="create this file once the readers (or the writer) exist")
    p.add_argument("--out", help="listen: write the samples as JSON lines here (default: stdout)")
    p.add_argument("--scalars", default="pressure_drop,flow_rate,inhaled_volume",
                   help="listen: the std_msgs/Float64 topics under /dpisim/ (default: the three every run publishes; "
                        "a scene with particles adds outlet_mass_flow,emitted_mass)")
    p.add_argument("--topic", default="/dpisim/input/flow_rate", help="publish: the input topic")
    p.add_argument("--samples", default="[]", help="publish: JSON list of [time_s, value] (a list of another length is sent as is)")
    p.add_argument("--period", type=float, default=0.0, help="publish: seconds between samples")
    p.add_argument("--commands", default="status", help="call: comma-separated services under /dpisim/, called in order")
    p.add_argument("--gap", type=float, default=0.0, help="call: seconds between two calls")
    return p.parse_args()


args = parse_args()
if not args.any_network:
    os.environ["CYCLONEDDS_URI"] = LOOPBACK_CONFIG

from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
import cyclonedds.idl.annotations as annotate  # noqa: E402
from cyclonedds.idl.types import float64, int32, int64, sequence, uint8, uint32, uint64  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402


# The ROS 2 message types, fields in .msg order (CDR is positional).
@dataclass
@annotate.final
class Float64(IdlStruct, typename="std_msgs::msg::dds_::Float64_"):
    data: float64


@dataclass
@annotate.final
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str


@dataclass
@annotate.final
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
@annotate.final
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
@annotate.final
class PointField(IdlStruct, typename="sensor_msgs::msg::dds_::PointField_"):
    name: str
    offset: uint32
    datatype: uint8
    count: uint32


@dataclass
@annotate.final
class PointCloud2(IdlStruct, typename="sensor_msgs::msg::dds_::PointCloud2_"):
    header: Header
    height: uint32
    width: uint32
    fields: sequence[PointField]
    is_bigendian: bool
    point_step: uint32
    row_step: uint32
    data: sequence[uint8]
    is_dense: bool


@dataclass
@annotate.final
class MultiArrayDimension(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    label: str
    size: uint32
    stride: uint32


@dataclass
@annotate.final
class MultiArrayLayout(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    dim: sequence[MultiArrayDimension]
    data_offset: uint32


@dataclass
@annotate.final
class Float64MultiArray(IdlStruct, typename="std_msgs::msg::dds_::Float64MultiArray_"):
    layout: MultiArrayLayout
    data: sequence[float64]


# std_srvs/srv/Trigger with the rmw_cyclonedds request header (client id, sequence number) in
# front: on the wire exactly the header followed by the message (both 8-aligned).
@dataclass
@annotate.final
class TriggerRequest(IdlStruct, typename="std_srvs::srv::dds_::Trigger_Request_"):
    client_id: uint64
    sequence: int64
    structure_needs_at_least_one_member: uint8


@dataclass
@annotate.final
class TriggerResponse(IdlStruct, typename="std_srvs::srv::dds_::Trigger_Response_"):
    client_id: uint64
    sequence: int64
    success: bool
    message: str


# sensor_msgs/PointField datatypes -> struct format.
POINT_FORMATS = {1: "b", 2: "B", 3: "h", 4: "H", 5: "i", 6: "I", 7: "f", 8: "d"}

# What the sink offers: reliable, volatile for data; reliable, transient local for events.
DATA_QOS = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)), Policy.Durability.Volatile,
               Policy.History.KeepLast(1000))
EVENTS_QOS = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)), Policy.Durability.TransientLocal,
                 Policy.History.KeepLast(1000))


def dds_name(ros_name: str) -> str:
    return "rt" + ros_name


def decode_cloud(c: PointCloud2) -> dict:
    data = bytes(c.data)
    fields = [{"name": f.name, "offset": f.offset, "datatype": f.datatype, "count": f.count} for f in c.fields]
    points = []
    for i in range(c.width * c.height):
        base = i * c.point_step
        points.append({f["name"]: struct.unpack_from("<" + POINT_FORMATS[f["datatype"]], data, base + f["offset"])[0]
                       for f in fields})
    return {"stamp_s": c.header.stamp.sec + 1e-9 * c.header.stamp.nanosec, "frame_id": c.header.frame_id,
            "height": c.height, "width": c.width, "fields": fields, "point_step": c.point_step,
            "row_step": c.row_step, "is_dense": c.is_dense, "points": points}


def valid(samples):
    """The samples with data (a writer leaving delivers an InvalidSample, a state change)."""
    return [s for s in samples if isinstance(s, IdlStruct)]


def listen(dp: DomainParticipant) -> int:
    readers = [(f"/dpisim/{name}", DataReader(dp, Topic(dp, dds_name(f"/dpisim/{name}"), Float64), qos=DATA_QOS),
                lambda m: m.data) for name in args.scalars.split(",")]
    readers.append(("/dpisim/particles", DataReader(dp, Topic(dp, dds_name("/dpisim/particles"), PointCloud2),
                                                    qos=DATA_QOS), decode_cloud))
    if args.ready:
        open(args.ready, "w").close()
    out = open(args.out, "w") if args.out else sys.stdout
    deadline = time.monotonic() + args.timeout
    # Handshake: the events reader comes only once every data reader has matched a writer, so a
    # run that waits for a subscriber on every topic (stream.ros2.wait_for_subscribers_s) starts
    # once this side of each match is made too, and no first sample is missed. Events are
    # transient local: the late reader still gets them all.
    while not all(reader.get_matched_publications() for _, reader, _ in readers):
        if time.monotonic() > deadline:
            print(f"ros2_peer: no writer matched on every data topic within {args.timeout} s", file=sys.stderr)
            return 3
        time.sleep(0.005)
    readers.append(("/dpisim/events", DataReader(dp, Topic(dp, dds_name("/dpisim/events"), String), qos=EVENTS_QOS),
                    lambda m: json.loads(m.data)))
    finished = False
    while not finished:
        if time.monotonic() > deadline:
            print(f"ros2_peer: no run_finished event within {args.timeout} s", file=sys.stderr)
            return 3
        got = 0
        for topic, reader, decode in readers:
            for sample in valid(reader.take(N=256)):
                got += 1
                value = decode(sample)
                ts = sample.sample_info.source_timestamp if sample.sample_info else None
                out.write(json.dumps({"topic": topic, "value": value, "source_timestamp_ns": ts}) + "\n")
                finished |= topic == "/dpisim/events" and value.get("event") == "run_finished"
        out.flush()
        if not got:
            time.sleep(0.002)
    # Samples of the other topics may still be on their way (or being repaired): drain until
    # dpisim's writers are gone (it closes its participant after its linger), within the timeout.
    while True:
        writers_left = any(reader.get_matched_publications() for _, reader, _ in readers)
        for topic, reader, decode in readers:
            for sample in valid(reader.take(N=256)):
                ts = sample.sample_info.source_timestamp if sample.sample_info else None
                out.write(json.dumps({"topic": topic, "value": decode(sample), "source_timestamp_ns": ts}) + "\n")
        if not writers_left or time.monotonic() > deadline:
            break
        time.sleep(0.01)
    out.flush()
    return 0


def publish(dp: DomainParticipant) -> int:
    samples = json.loads(args.samples)
    writer = DataWriter(dp, Topic(dp, dds_name(args.topic), Float64MultiArray), qos=DATA_QOS)
    if args.ready:
        open(args.ready, "w").close()
    deadline = time.monotonic() + args.timeout
    while not writer.get_matched_subscriptions():
        if time.monotonic() > deadline:
            print(f"ros2_peer: no subscriber on {args.topic} within {args.timeout} s", file=sys.stderr)
            return 3
        time.sleep(0.01)
    for s in samples:
        writer.write(Float64MultiArray(layout=MultiArrayLayout(dim=[], data_offset=0), data=[float(v) for v in s]))
        if args.period:
            time.sleep(args.period)
    if not writer.wait_for_acks(int(max(deadline - time.monotonic(), 0.1) * 1e9)):
        print(f"ros2_peer: the samples were not acknowledged within {args.timeout} s", file=sys.stderr)
        return 3
    return 0


# The ROS 2 services' default QoS: reliable, volatile, keep last 10.
SERVICE_QOS = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)), Policy.Durability.Volatile,
                  Policy.History.KeepLast(10))


def call(dp: DomainParticipant) -> int:
    commands = [c for c in args.commands.split(",") if c]
    client_id = int.from_bytes(os.urandom(8), "little")
    ends = {}
    for c in set(commands):
        name = f"/dpisim/{c}"
        writer = DataWriter(dp, Topic(dp, f"rq{name}Request", TriggerRequest), qos=SERVICE_QOS)
        reader = DataReader(dp, Topic(dp, f"rr{name}Reply", TriggerResponse), qos=SERVICE_QOS)
        ends[c] = (writer, reader)
    if args.ready:
        open(args.ready, "w").close()
    out = open(args.out, "w") if args.out else sys.stdout
    deadline = time.monotonic() + args.timeout
    # Both ends matched from here; the server's writer may match our reader a moment later,
    # so a call that got no reply is sent again (every command is idempotent).
    while not all(w.get_matched_subscriptions() and r.get_matched_publications() for w, r in ends.values()):
        if time.monotonic() > deadline:
            print(f"ros2_peer: the services {commands} did not match within {args.timeout} s", file=sys.stderr)
            return 3
        time.sleep(0.01)
    sequence = 0
    for k, c in enumerate(commands):
        if k and args.gap:
            time.sleep(args.gap)
        writer, reader = ends[c]
        sequence += 1
        reply = None
        sent = None
        while reply is None:
            now = time.monotonic()
            if now > deadline:
                print(f"ros2_peer: no reply from /dpisim/{c} within {args.timeout} s", file=sys.stderr)
                return 3
            if sent is None or now - sent > 2.0:
                writer.write(TriggerRequest(client_id=client_id, sequence=sequence, structure_needs_at_least_one_member=0))
                sent = now
            for r in valid(reader.take(N=16)):
                if r.client_id == client_id and r.sequence == sequence:
                    reply = r
            time.sleep(0.005)
        try:
            status = json.loads(reply.message)
        except ValueError:
            status = None
        out.write(json.dumps({"service": f"/dpisim/{c}", "success": reply.success, "message": reply.message,
                              "status": status}) + "\n")
        out.flush()
    return 0


def main() -> int:
    dp = DomainParticipant(args.domain)
    return {"listen": listen, "publish": publish, "call": call}[args.mode](dp)


if __name__ == "__main__":
    sys.exit(main())

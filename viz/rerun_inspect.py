#!/usr/bin/env python3
"""Summarise a dpisim rerun recording (run.rrd) as JSON, read with rerun-sdk's RrdReader.

    python3 -m pip install "rerun-sdk[datafusion]==0.36.3"    # the version of the rerun crate
    python3 viz/rerun_inspect.py out/dem_restitution_drop/run.rrd [--out summary.json]

Prints one JSON object:
  recordings, blueprints       the stores in the file (application_id, recording_id)
  has_footer                   whether the file ends with its manifest (a finished recording)
  blueprint_entities           entity paths of the (first) blueprint store
  entities                     per entity path: rows, static, timelines, columns
  series                       per entity with a `Scalars:scalars` column: sim_time_ns, step, values
  carriers, fines              rows, points per row, sim_time_ns per row, and the last row's
                               positions, radii and colours (packed RGBA u32)
  meshes                       per entity with a Mesh3D: vertices, triangles, albedo_factor
  events                       sim_time_ns, step, level, text of each TextLog row
  images                       per entity with an EncodedImage: sim_time_ns, step, media_type and
                               the SHA-256 of each blob
A chunk store may hold an entity in several chunks: rows are gathered over all of them, in
(step, sim_time) order.
"""

import argparse
import hashlib
import json
import sys

import pyarrow as pa
import rerun.experimental as rrx


def column(batch, name, cast=None):
    if name not in batch.schema.names:
        return None
    col = batch.column(name)
    if cast is not None:
        col = col.cast(cast)
    return col.to_pylist()


def store_chunks(reader, entry=None):
    return reader.stream(store=entry).to_chunks()


def has_footer(reader):
    """Whether the file ends with its manifest (a finished recording does; a stream saved by a
    killed process may not)."""
    try:
        reader.store()
        return True
    except Exception:
        return False


def summarise(path):
    reader = rrx.RrdReader(path)
    out = {
        "recordings": [{"application_id": s.application_id, "recording_id": s.recording_id} for s in reader.recordings()],
        "blueprints": [{"application_id": s.application_id, "recording_id": s.recording_id} for s in reader.blueprints()],
        "has_footer": has_footer(reader),
        "blueprint_entities": [],
        "entities": {},
        "series": {},
        "carriers": None,
        "fines": None,
        "meshes": {},
        "events": [],
        "images": {},
    }
    if reader.blueprints():
        out["blueprint_entities"] = sorted({str(c.entity_path) for c in store_chunks(reader, reader.blueprints()[0])})

    rows = {}  # entity -> list of row dicts
    for chunk in store_chunks(reader):
        entity = str(chunk.entity_path)
        e = out["entities"].setdefault(entity, {"rows": 0, "static": chunk.is_static, "timelines": [], "columns": []})
        e["rows"] += chunk.num_rows
        e["static"] = e["static"] and chunk.is_static
        e["timelines"] = sorted(set(e["timelines"]) | set(chunk.timeline_names))
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n != "rerun.controls.RowId"]
        e["columns"] = sorted(set(e["columns"]) | set(names))
        n = chunk.num_rows
        data = {name: column(batch, name) for name in names if name not in ("sim_time", "log_time")}
        sim_time = column(batch, "sim_time", pa.int64())
        for i in range(n):
            row = {name: values[i] for name, values in data.items()}
            row["sim_time_ns"] = sim_time[i] if sim_time is not None else None
            rows.setdefault(entity, []).append(row)

    def order(r):
        return (r.get("step") if r.get("step") is not None else -1, r["sim_time_ns"] if r["sim_time_ns"] is not None else -1)

    for entity, rs in rows.items():
        rs.sort(key=order)
        first = rs[0]
        if "Scalars:scalars" in first:
            out["series"][entity] = {
                "sim_time_ns": [r["sim_time_ns"] for r in rs],
                "step": [r.get("step") for r in rs],
                "values": [r["Scalars:scalars"][0] if r["Scalars:scalars"] else None for r in rs],
            }
        if "Mesh3D:vertex_positions" in first:
            out["meshes"][entity] = {
                "vertices": len(first["Mesh3D:vertex_positions"]),
                "triangles": len(first.get("Mesh3D:triangle_indices") or []),
                "normals": len(first.get("Mesh3D:vertex_normals") or []),
                "albedo_factor": (first.get("Mesh3D:albedo_factor") or [None])[0],
            }
        if "Points3D:positions" in first and (entity.endswith("/carriers") or entity.endswith("/fines")):
            last = rs[-1]
            out[entity.rsplit("/", 1)[1]] = {
                "rows": len(rs),
                "points": [len(r["Points3D:positions"]) for r in rs],
                "sim_time_ns": [r["sim_time_ns"] for r in rs],
                "step": [r.get("step") for r in rs],
                "last": {
                    "positions": last["Points3D:positions"],
                    "radii": last.get("Points3D:radii"),
                    "colors": last.get("Points3D:colors"),
                },
            }
        if "EncodedImage:blob" in first:
            out["images"][entity] = {
                "sim_time_ns": [r["sim_time_ns"] for r in rs],
                "step": [r.get("step") for r in rs],
                "media_type": [(r.get("EncodedImage:media_type") or [None])[0] for r in rs],
                "sha256": [hashlib.sha256(bytes(r["EncodedImage:blob"][0])).hexdigest() for r in rs],
            }
        if "TextLog:text" in first:
            for r in rs:
                out["events"].append({
                    "sim_time_ns": r["sim_time_ns"],
                    "step": r.get("step"),
                    "level": (r.get("TextLog:level") or [None])[0],
                    "text": r["TextLog:text"][0],
                })
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("rrd")
    ap.add_argument("--out", help="write the JSON here instead of stdout")
    args = ap.parse_args()
    try:
        summary = summarise(args.rrd)
    except Exception as e:  # the reader's own message names the problem
        print(f"{args.rrd}: cannot read the recording: {e}", file=sys.stderr)
        return 1
    text = json.dumps(summary)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

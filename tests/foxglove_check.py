"""Reads back a Foxglove scene that `sim-pool scene` wrote, with the Python `mcap`
library and Foxglove's published protobuf schemas, and holds it against what it was
made from, read by other means: the run's slabs as `replay --export` writes them,
the env's MJCF (`sim-pool mjcf`), MuJoCo's own forward kinematics (its Python
bindings) of the recorded qpos, metrics.jsonl, and the shipped Foxglove layout.

Prints one JSON object of what it found; tests/foxglove.rs asserts on it. Run by
that test with the venv .deps/py (launch/python-requirements.txt).
"""

import argparse
import json
import pathlib

import mujoco
import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import json_format
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

# docs/reference.md#observation: obs[0..15] is qpos[0..15], the ant's whole qpos.
ANT_NQ = 15
PUBLISHED = {"foxglove.SceneUpdate": SceneUpdate, "foxglove.FrameTransforms": FrameTransforms}
SEARCH_KINDS = ("population", "improved")


def read_slabs(export_dir):
    """The exported slabs as numpy arrays, by the layout the export wrote beside them."""
    layout = json.loads((export_dir / "slabs.layout.json").read_text())
    raw = np.fromfile(export_dir / "slabs.bin", dtype=np.uint8).reshape(-1, layout["size"])
    types = {"u64": "<u8", "u32": "<u4", "f32": "<f4"}

    def field(name):
        f = next(f for f in layout["fields"] if f["name"] == name)
        col = raw[:, f["offset"] : f["offset"] + f["size"]].copy().view(types[f["type"]])
        return col.reshape((len(raw), *f["shape"])) if f["shape"] else col[:, 0]

    kinds = layout["codes"]["header.job_kind"]
    return {
        "job_id": field("header.job_id"),
        "generation": field("header.generation"),
        "kind": [kinds[str(k)] for k in field("header.job_kind")],
        "goal_distance": field("header.goal_distance"),
        "steps": field("header.steps"),
        "obs": field("obs"),
    }


class JsonDecoderFactory(McapDecoderFactory):
    """JSON messages (the generation summaries) as Python objects."""

    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


def read_scene(path):
    """Every message: (topic, schema name, log time, decoded). Protobuf messages are
    decoded twice, with the schema in the file and with Foxglove's published one,
    and must agree."""
    out, disagreements, channels, metadata = [], 0, {}, {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[ProtobufDecoderFactory(), JsonDecoderFactory()])
        for m in reader.iter_metadata():
            metadata[m.name] = dict(m.metadata)
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            channels[channel.topic] = (schema.name if schema else None, schema.encoding if schema else None, channel.message_encoding)
            if channel.message_encoding == "protobuf":
                published = PUBLISHED[schema.name].FromString(message.data)
                if json_format.MessageToDict(published) != json_format.MessageToDict(decoded):
                    disagreements += 1
                decoded = published
            out.append((channel.topic, message.log_time, decoded))
    return out, disagreements, channels, metadata


def meta(entity):
    return {kv.key: kv.value for kv in entity.metadata}


def check(args):
    slabs = read_slabs(args.slabs)
    messages, disagreements, channels, metadata = read_scene(args.scene)
    scene_meta = metadata["nsrl.scene"]
    slot = int(scene_meta["generation_seconds"]) * 1_000_000_000
    step = int(scene_meta["step_nanos"])
    by_topic = {}
    for topic, t, msg in messages:
        by_topic.setdefault(topic, []).append((t, msg))

    model = mujoco.MjModel.from_xml_path(str(args.mjcf))
    data = mujoco.MjData(model)
    torso = model.body("torso").id
    in_ant = [bool(model.body_rootid[b] == torso) for b in range(model.nbody)]
    body_name = [model.body(b).name for b in range(model.nbody)]

    report = {"channels": {t: list(c) for t, c in channels.items()}, "decode_disagreements": disagreements, "metadata": scene_meta}

    # The maze and the ant: one message each, an entity per geom of the model (its
    # size, place and frame), plus the chasm and the goal in the maze.
    maze, ant = by_topic.get("/maze", []), by_topic.get("/ant", [])
    report["maze_messages"], report["ant_messages"] = len(maze), len(ant)
    entities = {}
    for t, msg in maze + ant:
        for e in msg.entities:
            entities[e.id] = e
    geom_problems = []
    for g in range(model.ngeom):
        name, body = model.geom(g).name, model.geom_bodyid[g]
        e = entities.get(name)
        if e is None:
            geom_problems.append(f"{name}: no entity")
            continue
        want_frame = "world" if body == 0 else body_name[body]
        if (e.frame_id, e.frame_locked) != (want_frame, body != 0):
            geom_problems.append(f"{name}: frame {e.frame_id} locked {e.frame_locked}")
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            c = e.cubes[0]
            pos = [c.pose.position.x, c.pose.position.y, c.pose.position.z]
            size = [c.size.x, c.size.y, c.size.z]
            if not (np.allclose(pos, model.geom_pos[g], atol=1e-12) and np.allclose(size, 2 * model.geom_size[g], atol=1e-12)):
                geom_problems.append(f"{name}: cube at {pos} of {size}")
    report["geom_problems"] = geom_problems
    report["maze_entities"] = sorted(e.id for _, msg in maze for e in msg.entities)
    report["ant_entities"] = len([e for _, msg in ant for e in msg.entities])

    # Paths: one per episode, each the recorded torso positions, coloured by origin.
    job_row = {int(j): i for i, j in enumerate(slabs["job_id"])}
    report["slabs"] = len(job_row)
    paths, point_mismatches, wrong_time, wrong_origin = 0, 0, 0, 0
    colours = {}
    best_jobs = {}
    for t, msg in by_topic.get("/paths", []):
        for e in msg.entities:
            paths += 1
            m = meta(e)
            row = job_row[int(m["job_id"])]
            g = int(slabs["generation"][row])
            wrong_time += t != g * slot
            wrong_origin += m["origin"] != slabs["kind"][row]
            steps = int(slabs["steps"][row])
            want = slabs["obs"][row][: steps + 1, :3].astype(np.float64)
            got = np.array([[p.x, p.y, p.z] for p in e.lines[0].points])
            point_mismatches += got.shape != want.shape or not np.array_equal(got, want)
            c = e.lines[0].color
            colours.setdefault(m["origin"], set()).add((c.r, c.g, c.b, c.a))
            if m["best"] == "true":
                best_jobs.setdefault(g, []).append(int(m["job_id"]))
    report["paths"] = paths
    report["path_point_mismatches"] = point_mismatches
    report["paths_at_wrong_time"] = wrong_time
    report["paths_of_wrong_origin"] = wrong_origin
    report["paths_by_origin"] = {o: sum(1 for k in slabs["kind"] if k == o) for o in colours}
    report["colours_by_origin"] = {o: sorted(c) for o, c in colours.items()}

    # The best episode of each generation (closest to the goal, the first of equals):
    # every body's pose at each step equals MuJoCo's forward kinematics of its qpos.
    transforms = {t: msg for t, msg in by_topic.get("/tf", [])}
    generations = sorted({int(g) for g, k in zip(slabs["generation"], slabs["kind"]) if k in SEARCH_KINDS})
    best_checked, steps_checked, fk_error, missing, block_start_error = [], 0, 0.0, 0, 0.0
    mujoco.mj_resetData(model, data)
    mujoco.mj_kinematics(model, data)
    rest = {body_name[b]: data.xpos[b].copy() for b in range(1, model.nbody)}
    for g in generations:
        rows = [i for i in range(len(slabs["job_id"])) if slabs["generation"][i] == g and slabs["kind"][i] in SEARCH_KINDS]
        best = rows[int(np.argmin([slabs["goal_distance"][i] for i in rows]))]
        job = int(slabs["job_id"][best])
        best_checked.append({"generation": g, "job_id": job, "marked_best": best_jobs.get(g, [])})
        for t in range(int(slabs["steps"][best]) + 1):
            msg = transforms.get(g * slot + t * step)
            if msg is None or len(msg.transforms) != model.nbody - 1:
                missing += 1
                continue
            data.qpos[:] = model.qpos0
            data.qpos[:ANT_NQ] = slabs["obs"][best][t][:ANT_NQ].astype(np.float64)
            mujoco.mj_kinematics(model, data)
            pose = {f.child_frame_id: f for f in msg.transforms}
            for b in range(1, model.nbody):
                f = pose[body_name[b]]
                if not in_ant[b]:
                    if t == 0:
                        got = [f.translation.x, f.translation.y, f.translation.z]
                        block_start_error = max(block_start_error, float(np.abs(np.array(got) - rest[body_name[b]]).max()))
                    continue
                got_pos = np.array([f.translation.x, f.translation.y, f.translation.z])
                got_quat = np.array([f.rotation.w, f.rotation.x, f.rotation.y, f.rotation.z])
                fk_error = max(fk_error, float(np.abs(got_pos - data.xpos[b]).max()), float(np.abs(got_quat - data.xquat[b]).max()))
            steps_checked += 1
    report["best"] = best_checked
    report["fk_steps_checked"] = steps_checked
    report["fk_steps_missing"] = missing
    report["fk_max_error"] = fk_error
    report["block_start_error"] = block_start_error
    report["bodies"] = model.nbody - 1
    report["ant_bodies"] = int(sum(in_ant))

    # Generation summaries: the metrics.jsonl lines, at their generation's slot.
    metrics = [json.loads(line) for line in args.metrics.read_text().splitlines() if line.strip()]
    summaries = by_topic.get("/nsrl/generations", [])
    report["summaries"] = len(summaries)
    report["summaries_equal_metrics"] = [m for _, m in summaries] == metrics
    report["summaries_at_wrong_time"] = sum(t != m["generation"] * slot for t, m in summaries)

    # The layout names only topics the scene has.
    layout = json.loads(args.layout.read_text())
    named = set()
    for panel, config in layout["configById"].items():
        if panel.startswith("3D!"):
            named.update(config.get("topics", {}))
        if panel.startswith("Plot!"):
            named.update(p["value"].split(".")[0] for p in config.get("paths", []))
            if "xAxisPath" in config:
                named.add(config["xAxisPath"]["value"].split(".")[0])
        if panel.startswith("RawMessages!"):
            named.add(config["topicPath"].split(".")[0])
    report["layout_topics"] = sorted(named)
    report["layout_topics_missing"] = sorted(named - set(channels))
    return report


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--scene", type=pathlib.Path, required=True)
    p.add_argument("--slabs", type=pathlib.Path, required=True, help="a `replay --export` directory")
    p.add_argument("--mjcf", type=pathlib.Path, required=True)
    p.add_argument("--metrics", type=pathlib.Path, required=True)
    p.add_argument("--layout", type=pathlib.Path, required=True)
    # numpy scalars as plain numbers.
    print(json.dumps(check(p.parse_args()), default=lambda o: o.item()))


if __name__ == "__main__":
    main()

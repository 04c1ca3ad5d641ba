#!/usr/bin/env python3
"""Load an nsrl run directory into pandas and numpy.

Run it with the Python environment launch/setup.sh makes (numpy, pandas, mcap):

    .deps/py/bin/python launch/load_run.py RUN_DIR            # a summary
    .deps/py/bin/python launch/load_run.py RUN_DIR --json     # the same, one JSON line

or import it:

    import sys; sys.path.insert(0, "launch")
    import load_run
    run = load_run.load("runs/quickstart")
    run.metrics    # DataFrame: metrics.jsonl, a row per generation
    run.archive    # DataFrame: archive.csv, x, y, generation, origin, novelty
    run.episodes   # DataFrame: a row per recorded slab, its header's fields
    run.obs        # float32 [slabs, 501, 30]: obs[i, t] is the observation before act[i, t]
    run.act        # float32 [slabs, 500, 8]

The slabs are read from the run's recordings (recording.mcap, then recording-1.mcap,
... of a resumed run) with the `mcap` package, in the order they were written. Their
layout is not hard-coded: each recording's `/nsrl/slabs` schema (encoding
`nsrl-pod`) describes the message's bytes as JSON (every field's name, type, byte
offset, size and shape, little-endian; see shared/src/recording.rs), and the numpy
dtype is built from that description. Header fields become columns (an array field
such as final_bc becomes final_bc_0, final_bc_1), and the schema's code tables add
names (job_kind_name, env_name). `load(RUN_DIR, arrays=False)` keeps the headers
only, for runs whose obs would not fit in memory (60 KB a slab).

Every slab recorded is there: a job re-issued to a second sim has two, and a resumed
run ran the generation it stopped in again. To count episodes as metrics.jsonl does,
keep job_kind_name population and improved and drop repeated job_id (keep="last").
A recording whose recorder was killed is read up to its last whole chunk, with a
warning. A torn last line of metrics.jsonl (a crash) is left out, with a warning.
"""

import argparse
import json
import re
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

METRICS_FILE = "metrics.jsonl"
ARCHIVE_FILE = "archive.csv"
RECORDING_FILE = "recording.mcap"
# A resumed run's later recordings: recording-1.mcap, recording-2.mcap, ...
LATER_RECORDING = re.compile(r"recording-([1-9][0-9]*)\.mcap")

SLAB_TOPIC = "/nsrl/slabs"
POD_ENCODING = "nsrl-pod"
RUN_METADATA = "nsrl.run"
HEADER_PREFIX = "header."
# The scalar types an nsrl-pod layout names, as numpy types without byte order.
POD_TYPES = {"u64": "u8", "u32": "u4", "f32": "f4"}
BYTE_ORDERS = {"little": "<"}


@dataclass
class Slabs:
    """The slabs of one or more recordings."""

    episodes: pd.DataFrame
    # The non-header fields (obs, act), each [slabs, *shape]; empty with arrays=False.
    arrays: dict = field(default_factory=dict)
    # The run's identity from the recording's nsrl.run metadata (run_id, env, algo, ...).
    info: dict = field(default_factory=dict)
    # The /nsrl/slabs schema's layout description, as the (first) recording declares it.
    layout: dict = field(default_factory=dict)


@dataclass
class Run:
    """What a run directory holds."""

    path: Path
    metrics: pd.DataFrame
    archive: pd.DataFrame
    slabs: Slabs

    @property
    def episodes(self) -> pd.DataFrame:
        return self.slabs.episodes

    @property
    def obs(self) -> np.ndarray:
        return self.slabs.arrays["obs"]

    @property
    def act(self) -> np.ndarray:
        return self.slabs.arrays["act"]


def load(run_dir, arrays=True) -> Run:
    """Reads RUN_DIR's metrics.jsonl, archive.csv and recordings."""
    path = Path(run_dir)
    if not (path / "config.toml").is_file():
        raise ValueError(f"{path} is not a run directory (no config.toml)")
    recordings = run_recordings(path)
    slabs = read_slabs(recordings, arrays=arrays) if recordings else Slabs(episodes=pd.DataFrame())
    return Run(path=path, metrics=read_metrics(path / METRICS_FILE), archive=read_archive(path / ARCHIVE_FILE), slabs=slabs)


def read_metrics(path) -> pd.DataFrame:
    """metrics.jsonl as a DataFrame; a torn last line is left out with a warning."""
    path = Path(path)
    if not path.exists():
        return pd.DataFrame()
    text = path.read_text()
    lines = text.splitlines()
    if lines and not text.endswith("\n"):
        try:
            json.loads(lines[-1])
        except json.JSONDecodeError:
            warnings.warn(f"{path}: its last line is torn (the run was killed while writing it?); left out", stacklevel=2)
            lines.pop()
    # Each line as json parses it: no guessing of dates or types from column names.
    return pd.DataFrame.from_records([json.loads(line) for line in lines])


def read_archive(path) -> pd.DataFrame:
    """archive.csv: every behaviour characteristic in the order it joined."""
    path = Path(path)
    return pd.read_csv(path) if path.exists() else pd.DataFrame()


def run_recordings(run_dir) -> list:
    """A run directory's recordings in the order the run wrote them."""
    numbered = []
    for p in Path(run_dir).iterdir():
        if p.name == RECORDING_FILE:
            numbered.append((0, p))
        elif m := LATER_RECORDING.fullmatch(p.name):
            numbered.append((int(m.group(1)), p))
    return [p for _, p in sorted(numbered)]


def slab_dtype(layout: dict, fields: list) -> np.dtype:
    """A numpy structured dtype for the named fields of an nsrl-pod layout."""
    order = BYTE_ORDERS.get(layout.get("byte_order"))
    if order is None:
        raise ValueError(f"the slab layout's byte order {layout.get('byte_order')!r} is not one this loader reads")
    names, formats, offsets = [], [], []
    for f in fields:
        base = POD_TYPES.get(f["type"])
        if base is None:
            raise ValueError(f"slab field {f['name']} has type {f['type']!r}, not one of {sorted(POD_TYPES)}")
        shape = tuple(f["shape"])
        dtype = np.dtype((order + base, shape)) if shape else np.dtype(order + base)
        if dtype.itemsize != f["size"]:
            raise ValueError(f"slab field {f['name']}: {f['type']} {list(shape)} is {dtype.itemsize} bytes, the layout says {f['size']}")
        names.append(f["name"])
        formats.append(dtype)
        offsets.append(f["offset"])
    itemsize = max((o + np.dtype(t).itemsize for o, t in zip(offsets, formats)), default=0)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": itemsize})


def read_slabs(recordings, arrays=True) -> Slabs:
    """The slabs of these recordings, in order, through the layout each one declares."""
    if isinstance(recordings, (str, Path)):
        recordings = [recordings]
    frames, parts = [], {}
    info, layout = {}, {}
    for rec in recordings:
        rec_layout, rec_info, messages = _slab_messages(rec, arrays)
        if not layout:
            layout, info = rec_layout, rec_info
        elif rec_layout and rec_layout != layout:
            raise ValueError(f"{rec}: its slab layout differs from {recordings[0]}'s")
        if not messages:
            continue
        headers, others = _split_fields(rec_layout)
        records = np.frombuffer(b"".join(messages), dtype=slab_dtype(rec_layout, headers + (others if arrays else [])))
        frames.append(_header_frame(records, headers, rec_layout.get("codes", {}), Path(rec).name))
        for f in others if arrays else []:
            parts.setdefault(f["name"], []).append(records[f["name"]])
    episodes = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    return Slabs(episodes=episodes, arrays={name: np.concatenate(p) for name, p in parts.items()}, info=info, layout=layout)


def _split_fields(layout):
    """A layout's header fields and its others (the arrays)."""
    fields = layout["fields"]
    return [f for f in fields if f["name"].startswith(HEADER_PREFIX)], [f for f in fields if not f["name"].startswith(HEADER_PREFIX)]


def _slab_messages(path, arrays):
    """(layout, run metadata, [message bytes]) of a recording's slab channel, in file
    order; of each message only the bytes its header (and with arrays, the rest) take."""
    layout, info, messages = {}, {}, []
    schemas, slab_channels, keep = {}, set(), 0
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel) and record.topic == SLAB_TOPIC:
                    schema = schemas.get(record.schema_id)
                    if schema is None or schema.encoding != POD_ENCODING or record.message_encoding != POD_ENCODING:
                        raise ValueError(f"{path}: channel {SLAB_TOPIC} is not {POD_ENCODING}-encoded")
                    channel_layout = json.loads(schema.data)
                    if layout and channel_layout != layout:
                        raise ValueError(f"{path}: two {SLAB_TOPIC} channels with different layouts")
                    layout = channel_layout
                    headers, others = _split_fields(layout)
                    keep = slab_dtype(layout, headers + (others if arrays else [])).itemsize
                    slab_channels.add(record.id)
                elif isinstance(record, Message) and record.channel_id in slab_channels:
                    if len(record.data) != layout["size"]:
                        raise ValueError(f"{path}: a slab message of {len(record.data)} bytes, the layout says {layout['size']}")
                    messages.append(bytes(record.data[:keep]))
                elif isinstance(record, Metadata) and record.name == RUN_METADATA:
                    info = dict(record.metadata)
        except McapError as e:
            # A recorder killed mid-write leaves its last chunk unfinished: what came before is whole.
            what = str(e) or type(e).__name__
            warnings.warn(f"{path}: {what}: read up to its last whole chunk ({len(messages)} slabs; its recorder was killed?)", stacklevel=2)
    return layout, info, messages


def _header_frame(records, header_fields, codes, recording) -> pd.DataFrame:
    columns = {}
    for f in header_fields:
        name = f["name"][len(HEADER_PREFIX):]
        values = records[f["name"]]
        if values.ndim == 1:
            columns[name] = values
        else:
            for i in range(values.shape[1]):
                columns[f"{name}_{i}"] = values[:, i]
        if f["name"] in codes:
            table = {int(k): v for k, v in codes[f["name"]].items()}
            columns[f"{name}_name"] = [table.get(int(v), str(v)) for v in values]
    frame = pd.DataFrame(columns)
    frame["recording"] = recording
    return frame


def summary(run: Run) -> dict:
    """What the command line prints: counts and shapes."""
    m, e = run.metrics, run.episodes
    return {
        "run_dir": str(run.path),
        "run": run.slabs.info,
        "generations": len(m),
        "episodes": int(m["episodes"].iloc[-1]) if len(m) else 0,
        "best_goal_distance": float(m["best_goal_distance"].min()) if len(m) else None,
        "archive_rows": len(run.archive),
        "slabs": len(e),
        "slabs_by_kind": {str(k): int(v) for k, v in e["job_kind_name"].value_counts().sort_index().items()} if len(e) else {},
        "arrays": {name: {"shape": list(a.shape), "dtype": str(a.dtype)} for name, a in run.slabs.arrays.items()},
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Load an nsrl run directory (metrics.jsonl, archive.csv, recordings) and summarise it.")
    parser.add_argument("run_dir", help="a run directory, e.g. runs/quickstart")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    parser.add_argument("--headers-only", action="store_true", help="read the slabs' headers only, not obs and act")
    args = parser.parse_args(argv)
    try:
        run = load(args.run_dir, arrays=not args.headers_only)
    except (OSError, ValueError, McapError) as e:
        print(f"load_run: {e}", file=sys.stderr)
        return 2
    s = summary(run)
    if args.json:
        print(json.dumps(s))
        return 0
    info = s["run"]
    if info:
        print(f"run {info.get('run_id')}: {info.get('env')} {info.get('algo')} (preset {info.get('preset')}), seed {info.get('seed')}")
    best = s["best_goal_distance"]
    print(f"metrics.jsonl: {s['generations']} generations, {s['episodes']} episodes" + (f", best goal distance {best:.3f}" if best is not None else ""))
    print(f"archive.csv: {s['archive_rows']} behaviour characteristics")
    kinds = ", ".join(f"{v} {k}" for k, v in s["slabs_by_kind"].items())
    print(f"recordings: {s['slabs']} slabs" + (f" ({kinds})" if kinds else ""))
    for name, a in s["arrays"].items():
        print(f"  {name}: {a['dtype']} {tuple(a['shape'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

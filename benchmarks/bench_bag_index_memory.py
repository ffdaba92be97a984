"""Memory of an open bag file's chunk indexes, packed (PackedOffsets) and as the library's dicts.

    .venv/bin/python benchmarks/bench_bag_index_memory.py [--topics 1317] [--chunks 600] [--per-chunk 1100]

The mcap library keeps the index of every chunk of the open file until the file closes (its
summary is written from them), and each holds a dict {channel id: offset} of the chunk's
channels. The surface's recorder flushes (ends a chunk) every 0.5 s on ~1,300 topics, so a file
split every 300 s holds ~600 chunk indexes of ~1,100 channels each: the defaults here. Each
case writes the same messages through `BagWriter` into a file of its own, flushing after
every `--per-chunk` messages, and reports the Python memory still held just before the file
closes (tracemalloc: the indexes, plus the writer's other state, the same in both), per chunk
and in all. Prints one JSON document.
"""
from __future__ import annotations

import argparse
import gc
import json
import sys
import tempfile
import tracemalloc
from pathlib import Path

from hexapod_ros.bag.rosbag2_bag import BagWriter
from hexapod_ros.bag.rosbag2_metadata import QosProfile

JOINTS = "sensor_msgs/msg/JointState"
PAYLOAD = bytes(range(256))  # a joint_states set is ~250 B of CDR


def held_by_open_file(directory: Path, packed: bool, topics: int, chunks: int, per_chunk: int) -> dict:
    names = [f"/surface/m{k // 8:03d}/topic{k % 8}" for k in range(topics)]
    writer = BagWriter(directory / "bag", compression="zstd", pack_chunk_indexes=packed)
    for name in names:
        writer.add_topic(name, JOINTS, [QosProfile(history="keep_last", depth=10)], update_metadata=False)
    gc.collect()
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    t = 1_700_000_000_000_000_000
    k = 0
    for _ in range(chunks):
        for _ in range(per_chunk):  # round robin: each chunk has min(per_chunk, topics) channels
            t += 1000
            writer.write(names[k % topics], t, PAYLOAD, t, k)
            k += 1
        writer.flush()
    gc.collect()
    held = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    writer.close()
    return {"held_mb": held / 2**20, "held_kb_per_chunk": held / chunks / 1024, "messages": k}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--topics", type=int, default=1317)
    parser.add_argument("--chunks", type=int, default=600, help="chunks in the open file (flushes)")
    parser.add_argument("--per-chunk", type=int, default=1100, help="messages per chunk")
    args = parser.parse_args()
    if min(args.topics, args.chunks, args.per_chunk) < 1:
        print("bench_bag_index_memory: --topics, --chunks and --per-chunk must be >= 1", file=sys.stderr)
        return 2
    result = {"benchmark": "bag_index_memory", "topics": args.topics, "chunks": args.chunks,
              "messages_per_chunk": args.per_chunk, "channels_per_chunk": min(args.topics, args.per_chunk)}
    with tempfile.TemporaryDirectory(prefix="bench-bag-index-") as work:
        for name, packed in (("dicts", False), ("packed", True)):
            result[name] = held_by_open_file(Path(work) / name, packed, args.topics, args.chunks, args.per_chunk)
    result["held_ratio_dicts_to_packed"] = result["dicts"]["held_mb"] / max(result["packed"]["held_mb"], 1e-9)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

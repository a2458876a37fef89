#!/usr/bin/env python3
"""Decode every channel of a vega shard with the stock `mcap` + `mcap-protobuf-support` packages.

Usage: read_shard.py SHARD.mcap [TOPIC=COUNT ...]

Prints the message count per topic as JSON, and exits non-zero when a message does not decode, a count
differs from the expected one, or a frame's messages disagree with the shard's conventions (log time =
publish time = frame_id x 100 ms, sequence = frame id, grids sized as FrameInfo says).
"""
import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

FRAME_PERIOD_NS = 100_000_000


def main() -> int:
    if len(sys.argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    path = sys.argv[1]
    expected = {}
    for arg in sys.argv[2:]:
        topic, _, count = arg.rpartition("=")
        expected[topic] = int(count)

    counts = {}
    grids = {}
    infos = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None, "no summary"
        assert summary.statistics is not None, "no statistics"
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert "vega.job" in metadata, f"no vega.job metadata: {list(metadata)}"
        job = metadata["vega.job"]
        for key in ("format", "format_version", "shard_index", "frame_start", "frame_end", "seed", "source",
                    "software_version", "models", "job_spec_toml"):
            assert key in job, f"vega.job lacks {key}"
        assert job["format"] == "vega-shard", job["format"]
        json.loads(job["models"])

        for schema, channel, message, decoded in reader.iter_decoded_messages():
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            assert message.log_time == message.publish_time, topic
            assert message.log_time % FRAME_PERIOD_NS == 0, (topic, message.log_time)
            frame_id = message.log_time // FRAME_PERIOD_NS
            assert message.sequence == frame_id % (1 << 32), (topic, message.sequence, frame_id)
            if topic in ("/vega/frame", "/vega/goals", "/vega/reject"):
                assert decoded.frame_id == frame_id, (topic, decoded.frame_id, frame_id)
            if topic == "/vega/frame":
                infos[frame_id] = decoded
            if topic in ("/bev/esdf", "/bev/classes"):
                grids[(topic, frame_id)] = decoded
            if topic == "/vega/goals":
                assert len(decoded.goals) == len(decoded.trajectories), frame_id
                for g, t in zip(decoded.goals, decoded.trajectories):
                    assert g.index == t.goal_index
                    assert len(t.controls) % 2 == 0 and len(t.poses) % 3 == 0 and len(t.path_100hz) % 2 == 0
            if topic == "/camera/image":
                assert decoded.format == "jpeg" and bytes(decoded.data[:2]) == b"\xff\xd8", topic

    for (topic, frame_id), grid in grids.items():
        info = infos[frame_id]
        nx, ny = info.grid.nx, info.grid.ny
        size = 4 if topic == "/bev/esdf" else 1
        assert grid.column_count == nx, (topic, grid.column_count, nx)
        assert grid.row_stride == nx * size and grid.cell_stride == size, topic
        assert len(grid.data) == nx * ny * size, (topic, len(grid.data))
        assert abs(grid.pose.position.x - info.grid.origin_x) < 1e-6, topic
        assert abs(grid.pose.position.y - info.grid.origin_y) < 1e-6, topic
        assert grid.frame_id == "robot", topic

    print(json.dumps(counts, sort_keys=True))
    ok = True
    for topic, n in expected.items():
        if counts.get(topic, 0) != n:
            print(f"{topic}: {counts.get(topic, 0)} messages, expected {n}", file=sys.stderr)
            ok = False
    unexpected = sorted(set(counts) - set(expected)) if expected else []
    if unexpected:
        print(f"unexpected topics: {unexpected}", file=sys.stderr)
        ok = False
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Reads a MineLoop log with the official MCAP Python library and its
protobuf decoder, which builds every message class from the schema stored in
the file (as Foxglove does), not from our own stubs. Every message of every
protobuf channel must decode; a few fields are checked for sense."""

import collections
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main(path: str) -> int:
    counts = collections.Counter()
    schemas = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] += 1
            schemas[channel.topic] = schema.name
            if channel.topic == "/sensor/lidar/lidar_top":
                assert decoded.point_stride == 24 and len(decoded.data) % 24 == 0, decoded.point_stride
                assert [fl.name for fl in decoded.fields] == ["x", "y", "z", "intensity", "t", "ring"]
            if channel.topic == "/sim/tf":
                assert decoded.transforms[0].parent_frame_id == "world"
            if channel.topic == "/gt/agents":
                assert decoded.agents and all(a.size.x >= a.size.y > 0 for a in decoded.agents), decoded
            if channel.topic == "/gt/occupancy":
                # Depth-major cells of two uint8 fields (label, visibility).
                assert [fl.name for fl in decoded.fields] == ["label", "visibility"], decoded.fields
                n = decoded.column_count * decoded.row_count
                assert decoded.row_stride == 2 * decoded.column_count
                assert decoded.slice_stride == 2 * n and len(decoded.data) % decoded.slice_stride == 0
                labels, seen = decoded.data[0::2], decoded.data[1::2]
                assert max(labels) <= 10 and any(seen), "labels in range, something seen"
            if channel.topic == "/sim/ego":
                assert decoded.stamp.sim_time.ToNanoseconds() == message.log_time
    for topic in sorted(counts):
        print(f"{topic:28} {schemas[topic]:32} {counts[topic]}")
    assert schemas.get("/sensor/lidar/lidar_top") == "foxglove.PointCloud", schemas
    assert schemas.get("/gt/scene") == "foxglove.SceneUpdate", schemas
    print(f"decoded {sum(counts.values())} messages on {len(counts)} channels from the schemas in the file")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))

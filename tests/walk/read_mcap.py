"""Reads an MCAP file with the mcap Python library (Foxglove's reference reader, independent of
the Rust writer) and prints what it holds as JSON: each channel's topic, encodings, schema and
message count, whether every message decodes (JSON messages as JSON; protobuf messages twice,
by Foxglove's published classes in foxglove-schemas-protobuf and by the FileDescriptorSet the
recording itself carries, as Foxglove decodes them), the fields of its first message, the span
of its log times and its closest two messages, and the number of chunks. Exit status 1 if the file does not read."""

import json
import sys

from mcap.reader import make_reader

from foxglove_decode import class_from_descriptor_set, decode_twice


def decode_protobuf(entry, schema, classes, data):
    """Decode by both classes; count what either refuses or where they disagree."""
    try:
        if schema.name not in classes:
            classes[schema.name] = class_from_descriptor_set(schema.name, schema.data)
    except Exception:  # noqa: BLE001 (a schema that does not load is a finding)
        entry["protobuf_errors"] += 1
        return
    published = decode_twice(schema.name, classes[schema.name], data)
    if published is None:
        entry["protobuf_errors"] += 1
        return
    if entry["first_fields"] is None:
        entry["first_fields"] = sorted(f.name for f, _ in published.ListFields())
        entry["first_data_bytes"] = len(getattr(published, "data", b""))


def main(path):
    channels = {}
    classes = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            print(f"{path}: no summary section", file=sys.stderr)
            return 1
        for schema, channel, message in reader.iter_messages():
            entry = channels.setdefault(
                channel.topic,
                {
                    "message_encoding": channel.message_encoding,
                    "schema": schema.name if schema else None,
                    "schema_encoding": schema.encoding if schema else None,
                    "schema_title": None,
                    "metadata": dict(channel.metadata),
                    "messages": 0,
                    "json_errors": 0,
                    "protobuf_errors": 0,
                    "first_fields": None,
                },
            )
            entry["messages"] += 1
            # The span of the channel's log times and its closest two messages.
            t_s = message.log_time * 1e-9
            if "first_s" not in entry:
                entry["first_s"], entry["min_gap_s"] = t_s, None
            else:
                gap_s = t_s - entry["last_s"]
                entry["min_gap_s"] = gap_s if entry["min_gap_s"] is None else min(entry["min_gap_s"], gap_s)
            entry["last_s"] = t_s
            if channel.message_encoding == "protobuf":
                decode_protobuf(entry, schema, classes, message.data)
                continue
            if schema is not None and entry["schema_title"] is None:
                entry["schema_title"] = json.loads(schema.data).get("title")
            try:
                decoded = json.loads(message.data)
            except ValueError:
                entry["json_errors"] += 1
                continue
            if entry["first_fields"] is None and isinstance(decoded, dict):
                entry["first_fields"] = sorted(decoded)
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        print(
            json.dumps(
                {
                    "channels": channels,
                    "chunks": len(summary.chunk_indexes),
                    "statistics_messages": sum(counts.values()),
                }
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))

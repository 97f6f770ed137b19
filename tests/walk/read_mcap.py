"""Reads an MCAP file with the mcap Python library (Foxglove's reference reader, independent of
the Rust writer) and prints what it holds as JSON: each channel's topic, encodings, schema and
message count, whether every message parses as JSON, the fields of its first message, and the
number of chunks. Exit status 1 if the file does not read."""

import json
import sys

from mcap.reader import make_reader


def main(path):
    channels = {}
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
                    "first_fields": None,
                },
            )
            if schema is not None and entry["schema_title"] is None:
                entry["schema_title"] = json.loads(schema.data).get("title")
            entry["messages"] += 1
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

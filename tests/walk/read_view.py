"""A Foxglove WebSocket client (the `foxglove.sdk.v1` protocol, spoken by the websockets
library, independent of the Rust server): connects to `hexapod view`, subscribes to every
channel it advertises and decodes each message twice, by Foxglove's published classes in
foxglove-schemas-protobuf and by the FileDescriptorSet the channel advertised, as the Foxglove
app does. Prints JSON: the server's name, and per topic its advertised encodings and schema,
how many messages came and how many did not decode, and a summary of the latest one.

    read_view.py URL SECONDS TOPIC=COUNT...

Stops when every TOPIC has had COUNT messages, or after SECONDS. Exit status 1 if it could not
connect or the server spoke something else."""

import base64
import json
import struct
import sys
import time

from websockets.sync.client import connect

from foxglove_decode import class_from_descriptor_set, decode_twice

MESSAGE_DATA = 0x01


def colour(c):
    return [round(c.r, 3), round(c.g, 3), round(c.b, 3)]


def summary(name, m, entry):
    """What the tests check of a message, by its schema."""
    if name == "foxglove.SceneUpdate":
        return {
            "entities": [
                {
                    "id": e.id,
                    "frame_id": e.frame_id,
                    "metadata": {kv.key: kv.value for kv in e.metadata},
                    "lines": [len(line.points) for line in e.lines],
                    "line_colours": [colour(line.color) for line in e.lines],
                    "spheres": len(e.spheres),
                    "sphere_colours": [colour(s.color) for s in e.spheres][:3],
                    "cubes": len(e.cubes),
                }
                for e in m.entities
            ]
        }
    if name == "foxglove.FrameTransform":
        entry.setdefault("child_frames", [])
        if m.child_frame_id not in entry["child_frames"]:
            entry["child_frames"].append(m.child_frame_id)
        return {"parent": m.parent_frame_id, "child": m.child_frame_id}
    if name == "foxglove.Grid":
        return {
            "column_count": m.column_count,
            "fields": [f.name for f in m.fields],
            "data_bytes": len(m.data),
        }
    if name == "foxglove.RawImage":
        return {"width": m.width, "height": m.height, "encoding": m.encoding}
    return {"fields": sorted(f.name for f, _ in m.ListFields())}


def main(url, seconds, wanted):
    out = {"server": None, "channels": {}}
    channels = {}
    with connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        if ws.subprotocol != "foxglove.sdk.v1":
            print(f"{url}: subprotocol {ws.subprotocol!r}", file=sys.stderr)
            return 1
        deadline = time.monotonic() + seconds
        next_subscription = 1
        subscriptions = {}
        while time.monotonic() < deadline:
            done = all(
                out["channels"].get(t, {}).get("messages", 0) >= n for t, n in wanted.items()
            )
            if done:
                break
            try:
                frame = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
            except TimeoutError:
                break
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "serverInfo":
                    out["server"] = op["name"]
                elif op["op"] == "advertise":
                    subscribe = []
                    for ch in op["channels"]:
                        own = None
                        if ch.get("schemaEncoding") == "protobuf":
                            own = class_from_descriptor_set(
                                ch["schemaName"], base64.b64decode(ch["schema"])
                            )
                        channels[ch["id"]] = (ch, own)
                        out["channels"][ch["topic"]] = {
                            "encoding": ch["encoding"],
                            "schema": ch["schemaName"],
                            "schema_encoding": ch.get("schemaEncoding"),
                            "messages": 0,
                            "errors": 0,
                            "last": None,
                        }
                        subscriptions[next_subscription] = ch["id"]
                        subscribe.append({"id": next_subscription, "channelId": ch["id"]})
                        next_subscription += 1
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subscribe}))
                continue
            if frame[0] != MESSAGE_DATA:
                continue
            subscription, _timestamp_ns = struct.unpack_from("<IQ", frame, 1)
            ch, own = channels[subscriptions[subscription]]
            entry = out["channels"][ch["topic"]]
            entry["messages"] += 1
            data = frame[13:]
            published = decode_twice(ch["schemaName"], own, data)
            if published is None:
                entry["errors"] += 1
                continue
            entry["last"] = summary(ch["schemaName"], published, entry)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    wanted = dict((t, int(n)) for t, n in (a.rsplit("=", 1) for a in sys.argv[3:]))
    sys.exit(main(sys.argv[1], float(sys.argv[2]), wanted))

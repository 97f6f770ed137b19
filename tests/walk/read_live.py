"""Subscribes to a running stack's bulk keys over Zenoh with the eclipse-zenoh Python package and
decodes every sample with foxglove-schemas-protobuf (Foxglove's published Python classes:
independent of the Rust encoder), until each key has brought enough samples or the time is up.
Prints, per key, the encodings seen, the samples decoded and refused, and what the first one
held, as JSON.

    read_live.py ENDPOINT SECONDS KEY=SCHEMA=COUNT...
"""

import array
import json
import sys
import threading
import time

import zenoh
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

CLASSES = {
    "foxglove.CameraCalibration": CameraCalibration,
    "foxglove.Grid": Grid,
    "foxglove.PointCloud": PointCloud,
    "foxglove.RawImage": RawImage,
}


def image_summary(message):
    """A depth image's size and what its pixels say: 16UC1 is little-endian millimetres."""
    out = {
        "width": message.width,
        "height": message.height,
        "encoding": message.encoding,
        "step": message.step,
    }
    depths = array.array("H")
    depths.frombytes(bytes(message.data))
    if sys.byteorder == "big":
        depths.byteswap()
    valid = sorted(d for d in depths if d > 0)
    out["invalid_fraction"] = 1 - len(valid) / max(len(depths), 1)
    out["median_mm"] = valid[len(valid) // 2] if valid else None
    # Around the image's centre, on the optical axis: the median of the valid pixels of the
    # 5 x 5 there (one may have dropped out).
    row, column, per_row = message.height // 2, message.width // 2, message.step // 2
    patch = sorted(
        depths[r * per_row + c]
        for r in range(row - 2, row + 3)
        for c in range(column - 2, column + 3)
        if 0 <= r * per_row + c < len(depths) and depths[r * per_row + c] > 0
    )
    out["centre_mm"] = patch[len(patch) // 2] if patch else None
    return out


def summary(message):
    """What a decoded message holds, for the test to check against what the stack sent."""
    out = {
        "frame_id": message.frame_id,
        "stamp_s": message.timestamp.seconds + message.timestamp.nanos * 1e-9,
    }
    if isinstance(message, CameraCalibration):
        out.update(
            width=message.width,
            height=message.height,
            distortion_model=message.distortion_model,
            D=list(message.D),
            K=list(message.K),
            P=list(message.P),
        )
        return out
    out["data_bytes"] = len(message.data)
    if isinstance(message, RawImage):
        out.update(image_summary(message))
        return out
    out["fields"] = [(f.name, f.offset, f.type) for f in message.fields]
    if isinstance(message, Grid):
        out["column_count"] = message.column_count
        out["cell_size"] = [message.cell_size.x, message.cell_size.y]
        out["cell_stride"] = message.cell_stride
        out["row_stride"] = message.row_stride
    else:
        out["point_stride"] = message.point_stride
    return out


def main(endpoint, seconds, wanted):
    lock = threading.Lock()
    seen = {key: {"encodings": [], "decoded": 0, "errors": [], "first": None} for key in wanted}
    done = threading.Event()

    def listener(key, schema, count):
        def on_sample(sample):
            entry = seen[key]
            encoding = str(sample.encoding)
            try:
                message = CLASSES[schema].FromString(bytes(sample.payload))
                first = summary(message)
                ok = True
            except Exception as e:  # noqa: BLE001 (any decode failure is a finding)
                ok, first = False, str(e)
            with lock:
                if encoding not in entry["encodings"]:
                    entry["encodings"].append(encoding)
                if ok:
                    entry["decoded"] += 1
                    if entry["first"] is None:
                        entry["first"] = first
                else:
                    entry["errors"].append(first)
                if all(seen[k]["decoded"] >= n for k, (_, n) in wanted.items()):
                    done.set()

        return on_sample

    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(config) as session:
        subscribers = [
            session.declare_subscriber(key, listener(key, schema, count))
            for key, (schema, count) in wanted.items()
        ]
        done.wait(seconds)
        time.sleep(0.1)
        for s in subscribers:
            s.undeclare()
    with lock:
        print(json.dumps(seen))
    return 0


if __name__ == "__main__":
    wanted = {}
    for spec in sys.argv[3:]:
        key, schema, count = spec.split("=")
        wanted[key] = (schema, int(count))
    sys.exit(main(sys.argv[1], float(sys.argv[2]), wanted))

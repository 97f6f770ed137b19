"""Decoding Foxglove's protobuf schemas twice, as the walk suite's independent readers do: by
Foxglove's published classes (foxglove-schemas-protobuf) and by the FileDescriptorSet that came
with the data (a recording's schema, a live channel's advertisement), as the Foxglove app does."""

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

PUBLISHED = {
    "foxglove.CameraCalibration": CameraCalibration,
    "foxglove.FrameTransform": FrameTransform,
    "foxglove.Grid": Grid,
    "foxglove.PointCloud": PointCloud,
    "foxglove.RawImage": RawImage,
    "foxglove.SceneUpdate": SceneUpdate,
}


def class_from_descriptor_set(name, data):
    """The message class that a schema's own FileDescriptorSet defines."""
    files = descriptor_pb2.FileDescriptorSet.FromString(data)
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def decode_twice(name, own_class, data):
    """The message as Foxglove's published class decodes it, or None when either class refuses
    the bytes or the two disagree."""
    try:
        own = own_class.FromString(data)
        published = PUBLISHED[name].FromString(data)
    except Exception:  # noqa: BLE001 (any decode failure is a finding)
        return None
    if own.SerializeToString(deterministic=True) != published.SerializeToString(
        deterministic=True
    ):
        return None
    return published

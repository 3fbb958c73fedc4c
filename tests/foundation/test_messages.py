"""Every message round-trips; random or truncated bytes never crash a decoder."""

import importlib
import pkgutil

import numpy as np
import pytest
from google.protobuf.descriptor import FieldDescriptor
from hypothesis import given, settings
from hypothesis import strategies as st

import resem3d.proto as proto_pkg
from resem3d import bus, frames, wire
from resem3d.proto import common_pb2, sensors_pb2


def all_message_types():
    types = []
    for info in pkgutil.iter_modules(proto_pkg.__path__):
        if info.name.endswith("_pb2"):
            module = importlib.import_module(f"resem3d.proto.{info.name}")
            for desc in module.DESCRIPTOR.message_types_by_name.values():
                types.append(getattr(module, desc.name))
    return types


MESSAGE_TYPES = all_message_types()


def fill(msg, depth=0):
    """Set every field of `msg` to a distinctive non-default value."""
    for field in msg.DESCRIPTOR.fields:
        if field.message_type is not None and field.message_type.GetOptions().map_entry:
            value_field = field.message_type.fields_by_name["value"]
            key = "k" if field.message_type.fields_by_name["key"].type == FieldDescriptor.TYPE_STRING else 1
            target = getattr(msg, field.name)
            if value_field.message_type is not None:
                fill(target[key], depth + 1)
            else:
                target[key] = _scalar(value_field)
            continue
        if field.type == FieldDescriptor.TYPE_MESSAGE:
            if depth > 3:
                continue
            if field.is_repeated:
                fill(getattr(msg, field.name).add(), depth + 1)
            else:
                fill(getattr(msg, field.name), depth + 1)
        elif field.is_repeated:
            getattr(msg, field.name).extend([_scalar(field), _scalar(field)])
        else:
            setattr(msg, field.name, _scalar(field))
    return msg


def _scalar(field):
    t = field.type
    if t == FieldDescriptor.TYPE_STRING:
        return f"{field.name}-value"
    if t == FieldDescriptor.TYPE_BYTES:
        return b"\x00\x01bytes"
    if t == FieldDescriptor.TYPE_BOOL:
        return True
    if t in (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT):
        return 1.5
    if t == FieldDescriptor.TYPE_ENUM:
        return field.enum_type.values[-1].number
    return 7


def test_there_are_messages():
    names = {t.DESCRIPTOR.full_name for t in MESSAGE_TYPES}
    for expected in ("resem3d.RgbdFrame", "resem3d.JointState", "resem3d.JointVelocityCommand",
                     "resem3d.GripperCommand", "resem3d.ConstraintSet", "resem3d.TaskRequest",
                     "resem3d.TaskStatus", "resem3d.SubtaskStatus", "resem3d.Health"):
        assert expected in names


@pytest.mark.parametrize("msg_type", MESSAGE_TYPES, ids=lambda t: t.DESCRIPTOR.full_name)
def test_round_trip(msg_type):
    msg = fill(msg_type())
    data = msg.SerializeToString()
    assert bus.decode(msg_type, data, str(bus.encoding_of(msg_type))) == msg


@pytest.mark.parametrize("msg_type", MESSAGE_TYPES, ids=lambda t: t.DESCRIPTOR.full_name)
@settings(max_examples=60, deadline=None)
@given(data=st.binary(max_size=256))
def test_random_bytes_never_crash(msg_type, data):
    try:
        bus.decode(msg_type, data)
    except bus.BadPayload:
        pass


@pytest.mark.parametrize("msg_type", MESSAGE_TYPES, ids=lambda t: t.DESCRIPTOR.full_name)
def test_truncated_messages_are_rejected_or_partial(msg_type):
    data = fill(msg_type()).SerializeToString()
    for cut in range(len(data)):
        try:
            bus.decode(msg_type, data[:cut])
        except bus.BadPayload:
            pass


def test_wrong_encoding_is_rejected():
    data = common_pb2.Header(seq=3).SerializeToString()
    with pytest.raises(bus.BadPayload, match="expected 'application/protobuf;resem3d.RgbdFrame'"):
        bus.decode(sensors_pb2.RgbdFrame, data, str(bus.encoding_of(common_pb2.Header)))


def _frame():
    rng = np.random.default_rng(1)
    color = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    depth = rng.integers(0, 5000, (6, 8), dtype=np.uint16)
    k = sensors_pb2.CameraIntrinsics(fx=5, fy=5, cx=4, cy=3, width=8, height=6)
    msg = frames.rgbd_message(color, depth, camera="c", intrinsics=k, camera_pose=np.eye(4), sim_time=1.0, seq=2)
    return msg, color, depth


def test_wire_blobs_are_a_plain_protobuf_encoding():
    msg, color, depth = _frame()
    payload = wire.encode(msg, frames.rgbd_blobs(color, depth))
    full = bus.decode(sensors_pb2.RgbdFrame, payload)
    assert full.color.data == color.tobytes() and full.depth.data == depth.tobytes()
    assert full.header.seq == 2 and full.color.width == 8
    # and the blob decoder reads both its own encoding and the standard one
    reference = sensors_pb2.RgbdFrame()
    reference.CopyFrom(full)
    for data in (payload, reference.SerializeToString()):
        meta, blobs = wire.decode(sensors_pb2.RgbdFrame, data, frames.RGBD_BLOBS)
        assert bytes(blobs["color.data"]) == color.tobytes()
        assert bytes(blobs["depth.data"]) == depth.tobytes()
        assert meta.color.data == b"" and meta.header.seq == 2 and meta.intrinsics.fx == 5
        view = frames.RgbdView.from_message(meta, blobs)
        assert np.array_equal(view.color, color)
        np.testing.assert_allclose(view.depth_m[depth > 0], depth[depth > 0] / 1000.0, rtol=1e-6)
        assert np.isnan(view.depth_m[depth == 0]).all()


def test_wire_rejects_paths_that_are_not_bytes_fields():
    with pytest.raises(KeyError, match="not a bytes field"):
        wire.decode(sensors_pb2.RgbdFrame, b"", ("camera_pose.position",))
    with pytest.raises(KeyError, match="not a field path"):
        wire.decode(sensors_pb2.RgbdFrame, b"", ("colour.data",))


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=512))
def test_wire_decode_random_bytes_never_crash(data):
    try:
        wire.decode(sensors_pb2.RgbdFrame, data, frames.RGBD_BLOBS)
    except Exception as exc:  # only decode errors are allowed
        from google.protobuf.message import DecodeError
        assert isinstance(exc, DecodeError), repr(exc)


def test_wire_decode_truncated_frames():
    from google.protobuf.message import DecodeError

    msg, color, depth = _frame()
    payload = wire.encode(msg, frames.rgbd_blobs(color, depth))
    for cut in range(0, len(payload), 7):
        try:
            meta, blobs = wire.decode(sensors_pb2.RgbdFrame, payload[:cut], frames.RGBD_BLOBS)
        except DecodeError:
            continue
        # what decodes must then fail the size checks rather than give wrong pixels
        try:
            frames.RgbdView.from_message(meta, blobs)
        except frames.BadImage:
            pass

import numpy as np
import pytest

from resem3d import frames
from resem3d.proto import common_pb2, sensors_pb2


def test_image_round_trip_every_encoding():
    rng = np.random.default_rng(0)
    cases = {
        common_pb2.RGB8: rng.integers(0, 256, (4, 5, 3), dtype=np.uint8),
        common_pb2.MONO8: rng.integers(0, 256, (4, 5), dtype=np.uint8),
        common_pb2.DEPTH_U16_MM: rng.integers(0, 65535, (4, 5), dtype=np.uint16),
        common_pb2.DEPTH_F32_M: rng.random((4, 5), dtype=np.float32),
        common_pb2.LABEL_U32: rng.integers(0, 2**31, (4, 5), dtype=np.uint32),
    }
    for encoding, array in cases.items():
        image = frames.to_image(array, encoding)
        assert np.array_equal(frames.image_array(image), array)


def test_padded_rows_are_read():
    array = np.arange(12, dtype=np.uint8).reshape(3, 4)
    padded = np.zeros((3, 6), np.uint8)
    padded[:, :4] = array
    image = common_pb2.Image(width=4, height=3, encoding=common_pb2.MONO8, step=6, data=padded.tobytes())
    assert np.array_equal(frames.image_array(image), array)


@pytest.mark.parametrize("image, message", [
    (common_pb2.Image(width=4, height=3, encoding=common_pb2.RGB8, data=b"\x00" * 35), "needs 36 bytes, got 35"),
    (common_pb2.Image(width=0, height=3, encoding=common_pb2.RGB8), "empty"),
    (common_pb2.Image(width=4, height=3, encoding=common_pb2.JPEG, data=b"x"), "not a raw pixel format"),
    (common_pb2.Image(width=4, height=3, encoding=common_pb2.MONO8, step=2, data=b"\x00" * 12), "shorter than a row"),
])
def test_bad_images_are_rejected_with_the_reason(image, message):
    with pytest.raises(frames.BadImage, match=message):
        frames.image_array(image)


def test_array_must_fit_the_encoding():
    with pytest.raises(frames.BadImage, match="does not fit RGB8"):
        frames.image_meta(np.zeros((4, 5), np.uint8), common_pb2.RGB8)
    with pytest.raises(frames.BadImage, match="dtype float64"):
        frames.image_meta(np.zeros((4, 5)), common_pb2.DEPTH_U16_MM)


def test_pose_matrix_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        pose = common_pb2.Pose(position=common_pb2.Vec3(x=1, y=-2, z=0.5),
                               orientation=common_pb2.Quaternion(w=q[0], x=q[1], y=q[2], z=q[3]))
        mat = frames.pose_matrix(pose)
        np.testing.assert_allclose(mat[:3, :3] @ mat[:3, :3].T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(frames.pose_matrix(frames.matrix_pose(mat)), mat, atol=1e-12)


def test_zero_quaternion_is_rejected():
    with pytest.raises(ValueError, match="not a valid quaternion"):
        frames.pose_matrix(common_pb2.Pose())


def test_rgbd_view_checks_intrinsics_against_the_image():
    color = np.zeros((4, 6, 3), np.uint8)
    depth = np.zeros((4, 6), np.uint16)
    k = sensors_pb2.CameraIntrinsics(fx=1, fy=1, cx=3, cy=2, width=640, height=480)
    msg = frames.rgbd_message(color, depth, camera="c", intrinsics=k, camera_pose=np.eye(4), sim_time=0, seq=0)
    msg.color.data, msg.depth.data = color.tobytes(), depth.tobytes()
    with pytest.raises(frames.BadImage, match="intrinsics are for 640x480, image is 6x4"):
        frames.RgbdView.from_message(msg)


def test_colour_and_depth_must_match():
    with pytest.raises(frames.BadImage, match="differ in size"):
        frames.rgbd_message(np.zeros((4, 6, 3), np.uint8), np.zeros((5, 6), np.uint16), camera="c",
                            intrinsics=sensors_pb2.CameraIntrinsics(), camera_pose=np.eye(4), sim_time=0, seq=0)

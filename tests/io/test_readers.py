"""Every reader on real files: frames, timestamps, intrinsics and poses come back right."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import DT_NS, H, K, W, pose_at, synthetic_frame
from ventura_viz.io import open_recording


def assert_frames_match(rec, n, tol=6.0):
    for i in (0, n // 2, n - 1):
        diff = np.abs(rec.frame(i).astype(float) - synthetic_frame(i).astype(float)).mean()
        assert diff < tol, f"frame {i} differs by {diff}"


def test_ros2_mcap_compressed(make_ros2_mcap):
    rec = open_recording(make_ros2_mcap(n=25))
    assert rec.format == "mcap-ros2" and len(rec) == 25
    assert rec.metadata["image_topic"] == "/camera/image/compressed"
    assert rec.metadata["pose_topic"] == "/odom"
    np.testing.assert_array_equal(rec.timestamps_ns, np.arange(25) * DT_NS)
    np.testing.assert_allclose(rec.intrinsics.K, K)
    assert rec.image_size == (W, H)
    assert_frames_match(rec, 25)
    np.testing.assert_allclose(rec.poses[7, :3, 3], pose_at(7)[0], atol=1e-9)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8", "mono16"])
def test_ros2_mcap_raw_encodings(make_ros2_mcap, encoding):
    rec = open_recording(make_ros2_mcap(n=5, raw_encoding=encoding))
    img = rec.frame(3)
    ref = synthetic_frame(3)
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    if encoding.startswith("mono"):
        np.testing.assert_array_equal(img[:, :, 1], ref[:, :, 0])
    else:
        np.testing.assert_array_equal(img, ref)


def test_random_access_is_position_independent(make_ros2_mcap):
    rec = open_recording(make_ros2_mcap(n=60))
    order = [59, 0, 31, 2, 45, 12]
    first = {i: rec.frame(i).copy() for i in order}
    rec._cache.clear()
    for i in reversed(order):
        np.testing.assert_array_equal(rec.frame(i), first[i])


def test_protobuf_mcap(protobuf_mcap):
    rec = open_recording(protobuf_mcap)
    assert rec.format == "mcap-protobuf" and len(rec) == 12
    assert rec.metadata["pose_topic"] == "/robot/pose"
    np.testing.assert_allclose(rec.intrinsics.K, K)
    assert_frames_match(rec, 12)
    np.testing.assert_allclose(rec.poses[5, :3, 3], pose_at(5)[0], atol=1e-9)


def test_ros1_bag(ros1_bag):
    rec = open_recording(ros1_bag)
    assert rec.format == "rosbag1" and len(rec) == 10
    assert rec.intrinsics is None and rec.has_poses
    assert_frames_match(rec, 10)
    np.testing.assert_allclose(rec.poses[4, :3, 3], pose_at(4)[0])


def test_ros2_db3_by_file_and_folder(ros2_db3):
    db3 = next(ros2_db3.glob("*.db3"))
    for path in (ros2_db3, db3):
        rec = open_recording(path)
        assert rec.format == "rosbag2" and len(rec) == 10
        assert_frames_match(rec, 10)


def test_mp4_with_sidecar_and_seeking(make_mp4):
    rec = open_recording(make_mp4(n=30))
    assert rec.format == "video" and len(rec) == 30
    np.testing.assert_allclose(np.diff(rec.timestamps_ns), DT_NS, atol=1e3)
    np.testing.assert_allclose(rec.intrinsics.K, K)
    assert rec.has_poses
    # H.264 is lossy; random order forces seeks across GOPs, then sequential continues.
    for i in (29, 3, 17, 18, 19, 0):
        diff = np.abs(rec.frame(i).astype(float) - synthetic_frame(i).astype(float)).mean()
        others = [np.abs(rec.frame(i).astype(float) - synthetic_frame(j).astype(float)).mean()
                  for j in (max(i - 3, 0), min(i + 3, 29)) if j != i]
        assert diff < min(others), f"frame {i} is not the frame asked for"


def test_image_folder_and_gnm(image_folder, gnm_folder):
    rec = open_recording(image_folder)
    assert rec.format == "image-folder" and len(rec) == 15 and not rec.has_poses
    np.testing.assert_array_equal(rec.frame(11), synthetic_frame(11))  # natural sort, PNG
    gnm = open_recording(gnm_folder)
    assert gnm.format == "gnm" and len(gnm) == 12 and gnm.has_poses
    assert gnm.fps == pytest.approx(4.0)
    assert gnm.path_length_m == pytest.approx(11 * 0.25)

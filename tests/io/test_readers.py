"""Every reader on real files: frames, timestamps, intrinsics and poses come back right."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from helpers import DT_NS, H, K, W, pose_at, run_cli, synthetic_frame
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


def test_sidecar_intrinsics_that_cannot_be_this_cameras_are_refused(make_mp4):
    """Review: intrinsics for 640x480 beside a 96x64 video, or a negative focal length, were
    taken as they were."""
    import json

    from ventura_viz.io import RecordingError

    path = make_mp4(n=5)
    sidecar = path.with_name(path.name + ".json")
    data = json.loads(sidecar.read_text())
    for change, needle in ((dict(width=640, height=480), "for 640x480 images"),
                           (dict(K=[[-5, 0, 48], [0, 70, 32], [0, 0, 1]]), "fx -5")):
        sidecar.write_text(json.dumps({**data, "intrinsics": {**data["intrinsics"], **change}}))
        with pytest.raises(RecordingError, match=needle) as err:
            open_recording(path)
        assert sidecar.name in str(err.value)


def test_folder_intrinsics_for_other_images_are_refused(image_folder):
    """An image folder's `recording.json` intrinsics are checked against its images, as a
    video's sidecar is against the video."""
    import json

    from ventura_viz.io import RecordingError

    h, w = synthetic_frame(0).shape[:2]
    sidecar = image_folder / "recording.json"
    good = {"K": [[50, 0, w / 2], [0, 50, h / 2], [0, 0, 1]], "width": w, "height": h}
    sidecar.write_text(json.dumps({"intrinsics": good}))
    assert open_recording(image_folder).intrinsics.width == w
    sidecar.write_text(json.dumps({"intrinsics": {**good, "width": w * 2}}))
    with pytest.raises(RecordingError, match=f"for {w * 2}x{h} images, the folder's "
                                             rf"\(0.png\) are {w}x{h}") as err:
        open_recording(image_folder)
    assert "recording.json" in str(err.value)
    for data, needle in (({"fps": -5}, "fps must be a positive number"),
                         ({"fps": "fast"}, "fps must be a positive number"),
                         ({"intrinsics": {"K": good["K"], "height": h}}, "lacks the key 'width'")):
        sidecar.write_text(json.dumps(data))
        with pytest.raises(RecordingError, match=needle):
            open_recording(image_folder)


def test_a_frame_of_another_size_is_a_bad_frame_not_a_crash(image_folder):
    """Review: one larger image in a folder broke optical flow with an OpenCV traceback in
    `info`, `autolabel` and the app. It is now a bad frame, named, like an undecodable one."""
    import cv2

    from ventura_viz.errors import FrameDecodeError

    h, w = synthetic_frame(0).shape[:2]
    cv2.imwrite(str(image_folder / "3.png"), np.zeros((h * 2, w * 2, 3), np.uint8))
    rec = open_recording(image_folder)
    assert rec.image_size == (w, h)
    with pytest.raises(FrameDecodeError, match=rf"frame 3 \(3.png\) is {w * 2}x{h * 2}, the "
                                               rf"recording's frames are {w}x{h}"):
        rec.frame(3)
    proc = run_cli("info", image_folder, "--verify", check=True)
    assert "1 frame(s) failed: [3]" in proc.stdout


def test_image_folder_and_gnm(image_folder, gnm_folder):
    rec = open_recording(image_folder)
    assert rec.format == "image-folder" and len(rec) == 15 and not rec.has_poses
    np.testing.assert_array_equal(rec.frame(11), synthetic_frame(11))  # natural sort, PNG
    gnm = open_recording(gnm_folder)
    assert gnm.format == "gnm" and len(gnm) == 12 and gnm.has_poses
    assert gnm.fps == pytest.approx(4.0)
    assert gnm.path_length_m == pytest.approx(11 * 0.25)



_RSS_AFTER_OPEN = """
import sys
from ventura_viz.io import open_recording
rec = open_recording(sys.argv[1])
assert len(rec) > 0
print(int(open("/proc/self/statm").read().split()[1]) * 4096)
"""


def _write_long(path, n):
    from ventura_viz.io.codecs import encode_jpeg
    from ventura_viz.io.mcap_writer import Ros2McapWriter
    from ventura_viz.io.recording import CameraIntrinsics

    jpeg = encode_jpeg(synthetic_frame(0, 320, 240), 90)
    with Ros2McapWriter(path) as w:
        for i in range(n):
            t = i * DT_NS
            w.compressed_image("/camera/image/compressed", t, jpeg)
            w.camera_info("/camera/camera_info", t, CameraIntrinsics(K, W, H))
            w.odometry("/odom", t, *pose_at(i))
    return path


@pytest.mark.skipif(not Path("/proc/self/statm").exists(), reason="needs /proc (Linux)")
def test_memory_of_an_open_recording_does_not_grow_with_length(tmp_path):
    """An open recording keeps a compact index (times, payload references, poses), not the
    decoded camera-info and odometry messages: those cost ~8 KB of resident memory per frame,
    so labelling a 10 000-frame log peaked 55 MB above a 3 000-frame one."""
    import subprocess
    import sys

    rss = {}
    for n in (1500, 4500):  # both fill the reader's (bounded) cache of decompressed chunks
        path = _write_long(tmp_path / f"rec_{n}.mcap", n)
        out = subprocess.run([sys.executable, "-c", _RSS_AFTER_OPEN, str(path)],
                             capture_output=True, text=True, check=True)
        rss[n] = int(out.stdout.split()[-1])
    per_frame = (rss[4500] - rss[1500]) / 3000
    print(f"resident memory per frame after open: {per_frame:.0f} bytes")
    assert per_frame < 1000, f"{per_frame:.0f} bytes per frame"


def test_long_recording_index_is_exact(tmp_path):
    path = _write_long(tmp_path / "rec.mcap", 500)
    rec = open_recording(path)
    assert len(rec) == 500 and rec.poses.shape == (500, 4, 4)
    np.testing.assert_allclose(rec.poses[499, :3, 3], pose_at(499)[0], atol=1e-9)
    np.testing.assert_allclose(rec.intrinsics.K, K)
    np.testing.assert_array_equal(rec.timestamps_ns, np.arange(500) * DT_NS)


def test_mp4_strided_reads_decode_on_instead_of_seeking(make_mp4):
    """A read ahead of the decoder with no keyframe between decodes on (filtered or strided
    exports used to seek, and decode a keyframe's worth of frames, for every frame)."""
    path = make_mp4(n=30)   # a keyframe every 8 frames
    sequential = [f for _, f in open_recording(path).iter_frames()]
    rec = open_recording(path)
    strided = list(range(0, 30, 3)) + [29, 5, 6]   # ahead, then back (must seek), then on
    for i in strided:
        np.testing.assert_array_equal(rec.frame(i), sequential[i], err_msg=f"frame {i}")
    # Seeks: 0 (the first read), 9 (keyframe 8 is past the decoder's next frame, 7), 24
    # (after 21) and the jump back to 5. 18 decodes on: its keyframe 16 is the next frame.
    assert rec.images.seeks == 4


def test_png_bytes_named_jpg_are_read_as_png(tmp_path):
    """The bytes decide the encoding, not the name (a real RC-car folder holds PNGs named
    .jpg): an export re-encodes them as the JPEG its images/*.jpg promise."""
    import cv2

    from ventura_viz.datasets.images import image_bytes

    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i}.png"), synthetic_frame(i)[:, :, ::-1])
        (folder / f"{i}.png").rename(folder / f"{i}.jpg")
    rec = open_recording(folder)
    assert rec.encoded(1).kind == "png"
    np.testing.assert_array_equal(rec.frame(1), synthetic_frame(1))   # PNG: lossless
    jpeg = image_bytes(rec, 1)
    assert jpeg.startswith(b"\xff\xd8") and cv2.imdecode(
        np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR).shape == (H, W, 3)

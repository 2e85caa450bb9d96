"""Round trips through `convert`, and a clear one-line error for every kind of bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from helpers import run_cli, synthetic_frame
from ventura_viz.errors import RecordingError
from ventura_viz.io import open_recording
from ventura_viz.io.mcap_writer import Ros2McapWriter


@pytest.mark.parametrize("source", ["ros1_bag", "ros2_db3", "protobuf_mcap", "gnm_folder"])
def test_convert_round_trip(request, tmp_path, source):
    src = request.getfixturevalue(source)
    out = tmp_path / "converted.mcap"
    run_cli("convert", src, out, check=True)
    a, b = open_recording(src), open_recording(out)
    assert b.format == "mcap-ros2" and len(a) == len(b)
    np.testing.assert_array_equal(a.timestamps_ns, b.timestamps_ns)
    for i in range(len(a)):
        np.testing.assert_array_equal(a.frame(i), b.frame(i))  # JPEG bytes copied, not re-encoded
    np.testing.assert_allclose(a.poses, b.poses, atol=1e-9)


def test_convert_video_round_trip(make_mp4, tmp_path):
    src = make_mp4(n=12)
    out = tmp_path / "video.mcap"
    run_cli("convert", src, out, check=True)
    a, b = open_recording(src), open_recording(out)
    np.testing.assert_array_equal(a.timestamps_ns, b.timestamps_ns)
    np.testing.assert_array_equal(a.frame(5), b.frame(5))  # raw frames stored losslessly (PNG)
    np.testing.assert_allclose(a.intrinsics.K, b.intrinsics.K)
    small = tmp_path / "video_jpeg.mcap"
    proc = run_cli("convert", "--jpeg", src, small, "--jpeg-quality", "90", check=True)
    assert "MB)" in proc.stdout
    c = open_recording(small)
    assert c.encoded(5).kind == "jpeg" and small.stat().st_size < out.stat().st_size
    assert np.abs(c.frame(5).astype(int) - a.frame(5)).mean() < 8   # JPEG: close, not equal
    bad = run_cli("convert", src, tmp_path / "x.mcap", "--jpeg", "--jpeg-quality", "0")
    assert bad.returncode == 2 and "not a JPEG quality" in bad.stderr
    bad = run_cli("convert", src, tmp_path / "x.mcap", "--jpeg-quality", "50")
    assert bad.returncode == 2 and "add --jpeg" in bad.stderr
    again = run_cli("convert", small, tmp_path / "again.mcap", "--jpeg", check=True)
    assert "--jpeg changed nothing: the frames are jpeg images already" in again.stdout


def test_info_json_keys(make_ros2_mcap):
    proc = run_cli("info", make_ros2_mcap(n=10), "--json", check=True)
    info = json.loads(proc.stdout)
    for key in ("format", "frames", "duration_s", "fps", "width", "height", "has_intrinsics",
                "has_poses", "image_topic", "pose_topic", "path_length_m"):
        assert key in info
    assert info["frames"] == 10 and info["fps"] == pytest.approx(10.0)
    assert info["has_intrinsics"] and info["has_poses"] and info["path_length_m"] > 0.9


def assert_clean_error(proc, *needles):
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_not_a_recording(tmp_path):
    bad = tmp_path / "notes.txt"
    bad.write_text("hello")
    assert_clean_error(run_cli("info", bad), "notes.txt", "not a recording")
    fake = tmp_path / "fake.mcap"
    fake.write_bytes(b"definitely not mcap")
    assert_clean_error(run_cli("info", fake), "fake.mcap", "not an MCAP")
    assert_clean_error(run_cli("info", tmp_path / "missing.mcap"), "missing.mcap", "no such")


def test_truncated_mcap_recovers_intact_part(make_ros2_mcap, tmp_path):
    path = make_ros2_mcap(n=40)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    rec = open_recording(cut)
    assert 0 < len(rec) < 40
    assert rec.metadata["recovered_messages"] > 0
    assert any("truncated" in w for w in rec.metadata["warnings"])
    assert np.abs(rec.frame(3).astype(float) - synthetic_frame(3)).mean() < 4
    proc = run_cli("info", cut)
    assert proc.returncode == 0 and "recovered" in proc.stdout
    tiny = tmp_path / "tiny.mcap"
    tiny.write_bytes(data[:200])
    assert_clean_error(run_cli("info", tiny), "tiny.mcap", "no frame")


def test_unknown_image_encoding(tmp_path):
    path = tmp_path / "yuv.mcap"
    with Ros2McapWriter(path) as w:
        w.raw_image("/camera/image_raw", 0, np.zeros((4, 4, 2), np.uint8), "yuv422")
    assert_clean_error(run_cli("info", path), "yuv.mcap", "unknown image encoding", "yuv422")


def test_no_image_topic_and_missing_chosen_topic(make_ros2_mcap, tmp_path):
    path = tmp_path / "odom_only.mcap"
    with Ros2McapWriter(path) as w:
        w.odometry("/odom", 0, [0, 0, 0], [0, 0, 0, 1])
    assert_clean_error(run_cli("info", path), "odom_only.mcap", "no image topic", "/odom")
    rec = make_ros2_mcap(n=3)
    assert_clean_error(run_cli("info", rec, "--image-topic", "/front/image"), "/front/image",
                       "does not exist")


def test_empty_video(tmp_path):
    import av

    path = tmp_path / "empty.mp4"
    with av.open(str(path), "w") as out:
        s = out.add_stream("libx264", rate=10)
        s.width, s.height = 64, 48
    assert_clean_error(run_cli("info", path), "empty.mp4")


def test_timestamps_going_backwards_are_sorted(make_ros2_mcap):
    times = np.arange(10) * 100_000_000
    times[[3, 4]] = times[[4, 3]]
    rec = open_recording(make_ros2_mcap(n=10, times=times))
    assert np.all(np.diff(rec.timestamps_ns) > 0)
    assert any("back in time" in w for w in rec.metadata["warnings"])
    # frame 3 (by time) is the image that was logged fourth
    got = rec.frame(3).astype(float)
    assert np.abs(got - synthetic_frame(4)).mean() < np.abs(got - synthetic_frame(3)).mean()


def test_undecodable_frame_is_skipped_and_reported(make_ros2_mcap):
    path = make_ros2_mcap(n=10, corrupt={4})
    rec = open_recording(path)
    assert len(rec) == 9 and rec.metadata["skipped_frames"] == 1
    proc = run_cli("info", path, "--json", check=True)
    assert any("not valid images" in w for w in json.loads(proc.stdout)["warnings"])


def test_open_recording_raises_library_error(tmp_path):
    with pytest.raises(RecordingError, match="no such file"):
        open_recording(tmp_path / "nope.bag")

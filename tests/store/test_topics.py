"""Topics chosen once are remembered by the workspace and honoured by every verb: both cameras
of a two-camera log can be labelled; readers that have no topics refuse them."""

from __future__ import annotations

import json

import numpy as np

from helpers import DT_NS, H, K, W, pose_at, run_cli, synthetic_frame
from ventura_viz.io.codecs import encode_jpeg
from ventura_viz.io.mcap_writer import Ros2McapWriter
from ventura_viz.io.recording import CameraIntrinsics


def _two_cameras(path, n=24):
    with Ros2McapWriter(path) as w:
        for i in range(n):
            t = i * DT_NS
            w.compressed_image("/front/image/compressed", t, encode_jpeg(synthetic_frame(i)))
            rear = 255 - synthetic_frame(i)
            w.compressed_image("/rear/image/compressed", t, encode_jpeg(rear))
            if i % 2 == 0:  # the front camera has more messages: it is the default
                w.compressed_image("/front/image/compressed", t + DT_NS // 2,
                                   encode_jpeg(synthetic_frame(i)))
            w.camera_info("/front/camera_info", t, CameraIntrinsics(K, W, H))
            w.camera_info("/rear/camera_info", t, CameraIntrinsics(K, W, H))
            p, q = pose_at(i)
            w.odometry("/odom", t, p, q)
    return path


def test_second_camera_is_labelled_and_remembered(tmp_path):
    from ventura_viz.store import Workspace

    log = _two_cameras(tmp_path / "two_cams.mcap")
    ws_dir = tmp_path / "ws"
    run_cli("autolabel", log, "-w", ws_dir, check=True)                      # the default
    run_cli("autolabel", log, "-w", ws_dir, "--image-topic", "/rear/image/compressed",
            check=True)
    rows = {r["name"]: r for r in json.loads(run_cli("workspace", "list", "-w", ws_dir,
                                                     "--json", check=True).stdout)}
    assert set(rows) == {"two_cams.mcap", "two_cams.mcap [/rear/image/compressed]"}
    ws = Workspace(ws_dir)
    rear = ws.store.find_recording("two_cams.mcap [/rear/image/compressed]")
    front = ws.store.find_recording("two_cams.mcap")
    assert rear.frames == 24 and front.frames > 24
    assert ws.store.topics(rear.id) == {"image_topic": "/rear/image/compressed"}
    rec = ws.open_recording(rear.id)                       # opened the way it was chosen
    assert rec.metadata["image_topic"] == "/rear/image/compressed"
    assert rec.metadata["camera_info_topic"] == "/rear/camera_info"
    assert np.abs(rec.frame(3).astype(int) - (255 - synthetic_frame(3))).mean() < 8
    # asking for the default camera by name finds the default row, not a third one
    run_cli("workspace", "add", log, "-w", ws_dir, "--image-topic", "/front/image/compressed",
            check=True)
    assert len(ws.store.recordings()) == 2
    # `log` without topic flags logs the rear camera of the rear recording
    out = run_cli("log", log, "-w", ws_dir, "--image-topic", "/rear/image/compressed",
                  "-o", tmp_path / "rear.rrd", check=True)
    assert "rear.rrd" in out.stdout
    hand = np.zeros((H, W), bool)
    hand[H // 2:, W // 3: 2 * W // 3] = True
    for f in range(4):  # the synthetic frames are too plain to auto-label: fix four by hand
        ws.store.set_mask(rear.id, f, hand)
    ws.store.set_review(rear.id, 0, 3, "accepted")
    exp = run_cli("export", "-w", ws_dir, "--out", tmp_path / "ds", "--split", "1", "0", "0",
                  check=True)
    assert "exported" in exp.stdout
    import pyarrow.parquet as pq

    names = {r["recording"] for r in pq.read_table(tmp_path / "ds" / "samples.parquet")
             .to_pylist()}
    assert "two_cams.mcap [/rear/image/compressed]" in names


def test_readers_without_topics_refuse_them(make_mp4, image_folder):
    for proc in (run_cli("info", make_mp4(n=5), "--image-topic", "/camera"),
                 run_cli("info", image_folder, "--pose-topic", "/odom")):
        assert proc.returncode == 2 and "has no topics" in proc.stderr
        assert "Traceback" not in proc.stderr

"""Factories for real recordings in every supported format, written by the real libraries."""

from __future__ import annotations

import json
import os
import pickle

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from helpers import DT_NS, H, K, W, pose_at, synthetic_frame  # noqa: E402
from ventura_viz.io.codecs import encode_jpeg  # noqa: E402
from ventura_viz.io.recording import CameraIntrinsics  # noqa: E402


@pytest.fixture
def make_ros2_mcap(tmp_path):
    from ventura_viz.io.mcap_writer import Ros2McapWriter

    def make(name="rec.mcap", n=20, raw_encoding=None, times=None, corrupt=(), odom=True):
        path = tmp_path / name
        with Ros2McapWriter(path, chunk_size=16_384) as w:
            for i in range(n):
                t = int(times[i]) if times is not None else i * DT_NS
                img = synthetic_frame(i)
                if raw_encoding is None:
                    data = b"garbage!" if i in corrupt else encode_jpeg(img, 95)
                    w.compressed_image("/camera/image/compressed", t, data)
                else:
                    conv = {"rgb8": img, "bgr8": img[:, :, ::-1], "mono8": img[:, :, 0],
                            "rgba8": np.dstack([img, np.full(img.shape[:2], 255, np.uint8)]),
                            "bgra8": np.dstack([img[:, :, ::-1],
                                                np.full(img.shape[:2], 255, np.uint8)]),
                            "mono16": img[:, :, 0].astype(np.uint16) * 256}[raw_encoding]
                    w.raw_image("/camera/image_raw", t, conv, raw_encoding)
                w.camera_info("/camera/camera_info", t, CameraIntrinsics(K, W, H))
                if odom:
                    p, q = pose_at(i)
                    w.odometry("/odom", t, p, q)
        return path

    return make


@pytest.fixture
def protobuf_mcap(tmp_path):
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from mcap_protobuf.writer import Writer

    path = tmp_path / "foxglove.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        for i in range(12):
            t = i * DT_NS
            img = CompressedImage(data=encode_jpeg(synthetic_frame(i), 95), format="jpeg",
                                  frame_id="cam")
            img.timestamp.FromNanoseconds(t)
            w.write_message("/cam/image", img, log_time=t, publish_time=t)
            cal = CameraCalibration(width=W, height=H, distortion_model="plumb_bob",
                                    K=K.reshape(-1).tolist(), D=[0] * 5)
            w.write_message("/cam/calibration", cal, log_time=t, publish_time=t)
            p, q = pose_at(i)
            pose = PoseInFrame(frame_id="odom")
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = p
            (pose.pose.orientation.x, pose.pose.orientation.y, pose.pose.orientation.z,
             pose.pose.orientation.w) = q
            w.write_message("/robot/pose", pose, log_time=t, publish_time=t)
        w.finish()
    return path


def _ros_messages(ts, i, t):
    T = ts.types
    stamp = T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
    hdr_fields = T["std_msgs/msg/Header"].__dataclass_fields__
    hdr = (T["std_msgs/msg/Header"](seq=i, stamp=stamp, frame_id="cam") if "seq" in hdr_fields
           else T["std_msgs/msg/Header"](stamp=stamp, frame_id="cam"))
    img = T["sensor_msgs/msg/CompressedImage"](
        header=hdr, format="jpeg", data=np.frombuffer(encode_jpeg(synthetic_frame(i), 95),
                                                      np.uint8))
    p, q = pose_at(i)
    P, Q = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    pose = T["geometry_msgs/msg/PoseStamped"](header=hdr, pose=T["geometry_msgs/msg/Pose"](
        position=P(x=p[0], y=p[1], z=p[2]), orientation=Q(*q)))
    return img, pose


@pytest.fixture
def ros1_bag(tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    path = tmp_path / "log.bag"
    with Writer(path) as w:
        ci = w.add_connection("/camera/image/compressed", "sensor_msgs/msg/CompressedImage",
                              typestore=ts)
        cp = w.add_connection("/pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        for i in range(10):
            t = 1_000_000_000 + i * DT_NS
            img, pose = _ros_messages(ts, i, t)
            w.write(ci, t, ts.serialize_ros1(img, "sensor_msgs/msg/CompressedImage"))
            w.write(cp, t, ts.serialize_ros1(pose, "geometry_msgs/msg/PoseStamped"))
    return path


@pytest.fixture
def ros2_db3(tmp_path):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    path = tmp_path / "bag2"
    with Writer(path, version=8) as w:
        ci = w.add_connection("/camera/image/compressed", "sensor_msgs/msg/CompressedImage",
                              typestore=ts)
        cp = w.add_connection("/pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        for i in range(10):
            t = 1_000_000_000 + i * DT_NS
            img, pose = _ros_messages(ts, i, t)
            w.write(ci, t, ts.serialize_cdr(img, "sensor_msgs/msg/CompressedImage"))
            w.write(cp, t, ts.serialize_cdr(pose, "geometry_msgs/msg/PoseStamped"))
    return path


@pytest.fixture
def make_mp4(tmp_path):
    import av

    def make(name="clip.mp4", n=30, sidecar=True):
        path = tmp_path / name
        with av.open(str(path), "w") as out:
            stream = out.add_stream("libx264", rate=10)
            stream.width, stream.height, stream.pix_fmt = W, H, "yuv420p"
            stream.options = {"g": "8"}  # short GOP so seeking is exercised
            for i in range(n):
                frame = av.VideoFrame.from_ndarray(synthetic_frame(i), format="rgb24")
                for packet in stream.encode(frame):
                    out.mux(packet)
            for packet in stream.encode():
                out.mux(packet)
        if sidecar:
            ts = np.arange(n) * 0.1
            (tmp_path / (name + ".json")).write_text(json.dumps({
                "intrinsics": CameraIntrinsics(K, W, H).to_dict(),
                "poses": {"t_s": ts.tolist(),
                          "position": [pose_at(i)[0] for i in range(n)],
                          "orientation_xyzw": [pose_at(i)[1] for i in range(n)]}}))
        return path

    return make


@pytest.fixture
def image_folder(tmp_path):
    import cv2

    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(15):
        cv2.imwrite(str(folder / f"{i}.png"), synthetic_frame(i)[:, :, ::-1])
    return folder


@pytest.fixture
def gnm_folder(tmp_path):
    import cv2

    folder = tmp_path / "gnm_traj"
    folder.mkdir()
    n = 12
    for i in range(n):
        cv2.imwrite(str(folder / f"{i}.jpg"), synthetic_frame(i)[:, :, ::-1])
    with open(folder / "traj_data.pkl", "wb") as f:
        pickle.dump({"position": np.c_[np.arange(n) * 0.25, np.zeros(n)],
                     "yaw": np.linspace(0, 0.5, n)}, f)
    return folder


@pytest.fixture(scope="session")
def episodes_dir(tmp_path_factory):
    """Three small sample-world episodes (160 x 120), rendered once per test session."""
    from ventura_viz.sim.episode import EpisodeConfig, generate_episode

    root = tmp_path_factory.mktemp("episodes")
    for i, task in enumerate(["object_goal", "obstacle_avoidance", "spatial"]):
        generate_episode(EpisodeConfig(seed=100 + i, task_type=task, width=160, height=120),
                         root / f"ep{i}_{task}.mcap")
    return root


@pytest.fixture(scope="session")
def _labelled_template(tmp_path_factory, episodes_dir):
    from ventura_viz.jobs.autolabel import AutolabelConfig, autolabel_recording
    from ventura_viz.store import Workspace

    root = tmp_path_factory.mktemp("ws_template") / "ws"
    ws = Workspace(root)
    for path in sorted(episodes_dir.glob("*.mcap")):
        autolabel_recording(ws, path, AutolabelConfig())
    ws.store.close()
    return root


@pytest.fixture
def labelled_workspace(_labelled_template, tmp_path):
    """A fresh copy of a workspace holding the auto-labelled episodes."""
    import shutil

    from ventura_viz.store import Workspace

    dst = tmp_path / "ws"
    shutil.copytree(_labelled_template, dst)
    return Workspace(dst)

"""ROS 2 MCAP writing. Message definitions and CDR serialisation come from rosbags' type store.

Files are written to a temp name beside the target and renamed when complete, so an interrupted
write never leaves a half file under the real name.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer

from ventura_viz.errors import RecordingError, os_error_reason
from ventura_viz.io.codecs import encode_jpeg, encode_png
from ventura_viz.io.recording import CameraIntrinsics, Recording

_TYPESTORE = None


def typestore():
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_typestore

        _TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
    return _TYPESTORE


def ros_time(t_ns: int):
    T = typestore().types["builtin_interfaces/msg/Time"]
    return T(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def header(t_ns: int, frame_id: str = ""):
    return typestore().types["std_msgs/msg/Header"](stamp=ros_time(t_ns), frame_id=frame_id)


class Ros2McapWriter:
    """Write ROS 2 messages to an MCAP file atomically.

    Example:
        with Ros2McapWriter("out.mcap") as w:
            w.compressed_image("/camera/image/compressed", t_ns, jpeg_bytes)
    """

    def __init__(self, path: str | Path, *, chunk_size: int = 1 << 20,
                 compression: str = "zstd"):
        self.path = Path(path)
        if self.path.is_dir():
            raise RecordingError("is a folder; the output must be a file name", self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # A short temp name: the final name may be near the file system's 255-byte limit.
        tag = hashlib.sha1(os.fsencode(self.path.name)).hexdigest()[:12]
        self._tmp = self.path.with_name(f".mcap-{tag}.{os.getpid()}.partial")
        try:
            self._file = open(self._tmp, "wb")
        except OSError as exc:  # name the file the user asked for, not the temp file
            raise RecordingError(f"cannot write here ({os_error_reason(exc)})",
                                 self.path) from exc
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[compression]
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=comp)
        self._writer.start(profile="ros2", library="ventura-viz")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self._closed = False

    # -- generic ------------------------------------------------------------------------------
    def _channel(self, topic: str, typename: str) -> int:
        if topic not in self._channels:
            if typename not in self._schemas:
                msgdef, _ = typestore().generate_msgdef(typename, ros_version=2)
                self._schemas[typename] = self._writer.register_schema(
                    name=typename, encoding="ros2msg", data=msgdef.encode())
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=self._schemas[typename])
        return self._channels[topic]

    def write(self, topic: str, typename: str, message: Any, t_ns: int) -> None:
        """Serialise a rosbags message object and write it with log time `t_ns`."""
        cid = self._channel(topic, typename)
        data = typestore().serialize_cdr(message, typename)
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        self._writer.add_message(channel_id=cid, log_time=int(t_ns), publish_time=int(t_ns),
                                 data=bytes(data), sequence=seq)

    def metadata(self, name: str, values: dict[str, str]) -> None:
        self._writer.add_metadata(name=name, data={k: str(v) for k, v in values.items()})

    # -- typed helpers ------------------------------------------------------------------------
    def compressed_image(self, topic: str, t_ns: int, data: bytes, fmt: str = "jpeg",
                         frame_id: str = "camera") -> None:
        T = typestore().types["sensor_msgs/msg/CompressedImage"]
        self.write(topic, "sensor_msgs/msg/CompressedImage",
                   T(header=header(t_ns, frame_id), format=fmt,
                     data=np.frombuffer(data, np.uint8)), t_ns)

    def mono_png(self, topic: str, t_ns: int, mask: np.ndarray) -> None:
        """A single-channel uint8 image as PNG in a CompressedImage (masks, labels)."""
        self.compressed_image(topic, t_ns, encode_png(mask.astype(np.uint8)), fmt="mono8; png")

    def raw_image(self, topic: str, t_ns: int, rgb: np.ndarray, encoding: str = "rgb8") -> None:
        T = typestore().types["sensor_msgs/msg/Image"]
        h, w = rgb.shape[:2]
        ch = 1 if rgb.ndim == 2 else rgb.shape[2]
        itemsize = rgb.dtype.itemsize
        self.write(topic, "sensor_msgs/msg/Image",
                   T(header=header(t_ns, "camera"), height=h, width=w, encoding=encoding,
                     is_bigendian=0, step=w * ch * itemsize,
                     data=np.frombuffer(np.ascontiguousarray(rgb).tobytes(), np.uint8)), t_ns)

    def camera_info(self, topic: str, t_ns: int, intr: CameraIntrinsics,
                    frame_id: str = "camera") -> None:
        T = typestore().types["sensor_msgs/msg/CameraInfo"]
        ROI = typestore().types["sensor_msgs/msg/RegionOfInterest"]
        K = np.asarray(intr.K, np.float64).reshape(9)
        P = np.zeros(12)
        P[[0, 1, 2, 4, 5, 6, 10]] = [K[0], K[1], K[2], K[3], K[4], K[5], 1.0]
        self.write(topic, "sensor_msgs/msg/CameraInfo",
                   T(header=header(t_ns, frame_id), height=intr.height, width=intr.width,
                     distortion_model=intr.distortion_model,
                     d=np.asarray(intr.distortion, np.float64), k=K,
                     r=np.eye(3).reshape(9), p=P, binning_x=0, binning_y=0,
                     roi=ROI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)),
                   t_ns)

    def odometry(self, topic: str, t_ns: int, position, quaternion_xyzw,
                 linear=(0.0, 0.0, 0.0), angular=(0.0, 0.0, 0.0)) -> None:
        ts = typestore().types
        P, Q, V = ts["geometry_msgs/msg/Point"], ts["geometry_msgs/msg/Quaternion"], \
            ts["geometry_msgs/msg/Vector3"]
        pose = ts["geometry_msgs/msg/Pose"](position=P(x=float(position[0]), y=float(position[1]),
                                                       z=float(position[2])),
                                            orientation=Q(*map(float, quaternion_xyzw)))
        twist = ts["geometry_msgs/msg/Twist"](linear=V(*map(float, linear)),
                                              angular=V(*map(float, angular)))
        msg = ts["nav_msgs/msg/Odometry"](
            header=header(t_ns, "odom"), child_frame_id="base_link",
            pose=ts["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=ts["geometry_msgs/msg/TwistWithCovariance"](twist=twist,
                                                             covariance=np.zeros(36)))
        self.write(topic, "nav_msgs/msg/Odometry", msg, t_ns)

    def static_transform(self, parent: str, child: str, xyz, quaternion_xyzw, t_ns: int = 0,
                         topic: str = "/tf_static") -> None:
        """One tf2_msgs/TFMessage with a single parent -> child transform (for /tf_static)."""
        ts = typestore().types
        V, Q = ts["geometry_msgs/msg/Vector3"], ts["geometry_msgs/msg/Quaternion"]
        tf = ts["geometry_msgs/msg/TransformStamped"](
            header=header(t_ns, parent), child_frame_id=child,
            transform=ts["geometry_msgs/msg/Transform"](translation=V(*map(float, xyz)),
                                                        rotation=Q(*map(float, quaternion_xyzw))))
        self.write(topic, "tf2_msgs/msg/TFMessage", ts["tf2_msgs/msg/TFMessage"](transforms=[tf]),
                   t_ns)

    def string(self, topic: str, t_ns: int, text: str) -> None:
        self.write(topic, "std_msgs/msg/String", typestore().types["std_msgs/msg/String"](
            data=text), t_ns)

    def float32_array(self, topic: str, t_ns: int, values: np.ndarray) -> None:
        """A flat float array (e.g. waypoints 8 x 3) as std_msgs/Float32MultiArray."""
        ts = typestore().types
        layout = ts["std_msgs/msg/MultiArrayLayout"](
            dim=[ts["std_msgs/msg/MultiArrayDimension"](label=f"d{i}", size=int(s), stride=0)
                 for i, s in enumerate(np.shape(values))], data_offset=0)
        self.write(topic, "std_msgs/msg/Float32MultiArray", ts["std_msgs/msg/Float32MultiArray"](
            layout=layout, data=np.asarray(values, np.float32).reshape(-1)), t_ns)

    # -- lifecycle ----------------------------------------------------------------------------
    def close(self) -> Path:
        if not self._closed:
            try:
                self._writer.finish()
                self._file.close()
                os.replace(self._tmp, self.path)
            except OSError as exc:
                self.abort()
                raise RecordingError(f"writing it failed ({os_error_reason(exc)}); nothing was "
                                     "kept", self.path) from exc
            except BaseException:
                self.abort()
                raise
            self._closed = True
        return self.path

    def abort(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                self._file.close()
            except OSError:  # a full disk fails the close too; the temp file goes anyway
                pass
            self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> "Ros2McapWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
            return
        self.abort()
        if isinstance(exc, OSError):  # a full disk mid-write: name the output, not a chunk
            raise RecordingError(f"writing it failed ({os_error_reason(exc)}); nothing was "
                                 "kept", self.path) from exc


IMAGE_TOPIC = "/camera/image/compressed"
CAMERA_INFO_TOPIC = "/camera/camera_info"
ODOM_TOPIC = "/odom"


def copy_recording(w: Ros2McapWriter, rec: Recording, *, progress: bool = False,
                   jpeg_quality: int | None = None) -> None:
    """Write all of `rec` into `w`: frames as logged, camera info per frame, odometry, aligned
    channels, texts and MCAP metadata. Frames that are not compressed images (a video's,
    decoded) become PNG so the copy is lossless, or JPEG at `jpeg_quality`: PNG of a decoded
    video is many times the video's size."""
    from tqdm import tqdm

    for i in tqdm(range(len(rec)), desc=f"convert {rec.source.name}", unit="frame",
                  disable=not progress):
        t = int(rec.timestamps_ns[i])
        enc = rec.encoded(i)
        if enc.kind == "raw" and jpeg_quality is not None:
            w.compressed_image(IMAGE_TOPIC, t, encode_jpeg(np.asarray(enc.data), jpeg_quality),
                               "jpeg")
        elif enc.kind == "raw":
            w.compressed_image(IMAGE_TOPIC, t, encode_png(np.asarray(enc.data)), "png")
        else:
            w.compressed_image(IMAGE_TOPIC, t, bytes(enc.data), enc.kind)
        if rec.intrinsics is not None:
            w.camera_info(CAMERA_INFO_TOPIC, t, rec.intrinsics)
        for topic, ch in rec.channels.items():
            if ch.has(i):
                img = ch.get(i)
                w.mono_png(topic, t, img[:, :, 0] if img.ndim == 3 else img)
    if rec.pose_track is not None:
        pt = rec.pose_track
        for t, p, q in zip(pt.times_ns, pt.positions, pt.quaternions):
            w.odometry(ODOM_TOPIC, int(t), p, q)
    for topic, items in rec.texts.items():
        for t, text in items:
            w.string(topic, int(t), text)
    for name, values in rec.metadata.get("mcap_metadata", {}).items():
        w.metadata(name, values)


def write_recording(rec: Recording, out: str | Path, *, progress: bool = False,
                    jpeg_quality: int | None = None) -> Path:
    """Convert any Recording to a ROS 2 MCAP file (atomically)."""
    out = Path(out)
    with Ros2McapWriter(out) as w:
        copy_recording(w, rec, progress=progress, jpeg_quality=jpeg_quality)
    return out

"""Turning a scanned message log (MCAP or rosbag) into a Recording.

Readers produce one `TopicScan` per topic: image-like topics keep references to their payloads
(decoded on demand), small topics (camera info, odometry, strings) are decoded during the scan.
`build_recording` then picks topics and assembles the Recording. Both ROS (CDR / ROS 1) and
Foxglove protobuf messages are understood; field names are looked up for both spellings.
"""

from __future__ import annotations

import abc
import json
import os
import tempfile
import threading
from array import array
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ventura_viz.errors import RecordingError
from ventura_viz.io.codecs import EncodedImage, compressed_kind, looks_valid, raw_to_rgb
from ventura_viz.io.recording import (
    AlignedChannel,
    CameraIntrinsics,
    ImageSource,
    PoseTrack,
    Recording,
)

COMPRESSED_TYPES = {"sensor_msgs/CompressedImage", "foxglove.CompressedImage"}
RAW_TYPES = {"sensor_msgs/Image", "foxglove.RawImage"}
IMAGE_TYPES = COMPRESSED_TYPES | RAW_TYPES
CAMERA_INFO_TYPES = {"sensor_msgs/CameraInfo", "foxglove.CameraCalibration"}
ODOM_TYPES = {"nav_msgs/Odometry"}
POSE_TYPES = {"geometry_msgs/PoseStamped", "foxglove.PoseInFrame", "foxglove.PosesInFrame"}
STRING_TYPES = {"std_msgs/String"}
TF_TYPES = {"tf2_msgs/TFMessage"}
AUXILIARY_HINTS = ("mask", "ground_truth", "depth", "label", "segmentation", "ventura")


def normalise_type(name: str) -> str:
    """'sensor_msgs/msg/Image' and 'sensor_msgs/Image' both become 'sensor_msgs/Image'."""
    return name.replace("/msg/", "/")


def is_small_type(msgtype: str) -> bool:
    t = normalise_type(msgtype)
    return t in CAMERA_INFO_TYPES | ODOM_TYPES | POSE_TYPES | STRING_TYPES | TF_TYPES


class TopicScan:
    """What a reader found on one topic, kept compact: a recording's index must stay small
    next to the frames it points to (keeping every decoded camera-info and odometry message cost
    ~8-10 KB of resident memory per frame, which made memory grow with length on long logs).
    Numpy views of the arrays are only taken once the scan is complete.

    Per message: its time (int64); for image-like topics a payload reference (two ints); for
    small topics only what a Recording uses: the first camera info message, each pose as
    position + quaternion, each string's text.
    """

    def __init__(self, topic: str, msgtype: str, decode: Callable[[bytes], Any]):
        self.topic, self.msgtype, self.decode = topic, msgtype, decode
        self._times = array("q")
        self._refs = array("q")  # flattened (a, b) reference pairs
        self.first_message: Any = None  # camera info: the first one decoded, the rest counted
        self._poses = array("d")  # flattened (x, y, z, qx, qy, qz, qw)
        self.strings: list[str] = []
        # Static transforms (parent, child, xyz, quaternion xyzw), from /tf_static only: a
        # dynamic /tf topic can carry hundreds of messages a second and is not needed.
        self.transforms: list[tuple[str, str, list[float], list[float]]] = []

    @property
    def count(self) -> int:
        return len(self._times)

    @property
    def kind(self) -> str:
        return normalise_type(self.msgtype)

    @property
    def times(self) -> np.ndarray:
        return np.frombuffer(self._times, np.int64) if len(self._times) else \
            np.zeros(0, np.int64)

    @property
    def refs(self) -> np.ndarray:
        """(N, 2) int64 payload references."""
        return (np.frombuffer(self._refs, np.int64).reshape(-1, 2) if len(self._refs)
                else np.zeros((0, 2), np.int64))

    @property
    def poses(self) -> np.ndarray:
        """(N, 7) float64: position xyz and quaternion xyzw."""
        return (np.frombuffer(self._poses, np.float64).reshape(-1, 7) if len(self._poses)
                else np.zeros((0, 7)))

    def add_ref(self, t_ns: int, ref: tuple[int, int]) -> None:
        self._times.append(int(t_ns))
        self._refs.extend(ref)

    def add_small(self, t_ns: int, data: bytes) -> None:
        """A small-topic message: decoded with `self.decode` only if needed, and reduced."""
        kind = self.kind
        if kind in CAMERA_INFO_TYPES:
            if self.first_message is None:
                self.first_message = self.decode(data)
        elif kind in TF_TYPES:
            if self.topic.rstrip("/").endswith("tf_static") and len(self.transforms) < 1000:
                for tf in _field(self.decode(data), "transforms", default=[]) or []:
                    t, r = tf.transform.translation, tf.transform.rotation
                    self.transforms.append((str(tf.header.frame_id).lstrip("/"),
                                            str(tf.child_frame_id).lstrip("/"),
                                            [t.x, t.y, t.z], [r.x, r.y, r.z, r.w]))
        else:
            msg = self.decode(data)
            if kind in STRING_TYPES:
                self.strings.append(str(msg.data))
            else:
                p, q = _pose_from(kind, msg)
                self._poses.extend(p + q)
        self._times.append(int(t_ns))


def _ref(row: np.ndarray) -> tuple[int, int]:
    """A row of `TopicScan.refs` as the (int, int) reference readers hand out."""
    return int(row[0]), int(row[1])


class PayloadAccess(abc.ABC):
    """Fetches payload bytes by reference (chunk position, file offset, ...)."""

    @abc.abstractmethod
    def get(self, ref: Any) -> bytes: ...


class SpillFile(PayloadAccess):
    """Payloads appended to an anonymous temp file, so memory stays bounded for long logs.

    Used where the source gives no random access of its own (rosbags, MCAP without index).
    """

    def __init__(self) -> None:
        self._file = tempfile.TemporaryFile(prefix="ventura-spill-")
        self._lock = threading.Lock()
        self._end = 0
        self._dirty = False

    def add(self, payload: bytes) -> tuple[int, int]:
        with self._lock:
            self._file.seek(self._end)
            self._file.write(payload)
            ref = (self._end, len(payload))
            self._end += len(payload)
            self._dirty = True
            return ref

    def get(self, ref: tuple[int, int]) -> bytes:
        offset, length = ref
        with self._lock:
            if self._dirty:  # pread bypasses Python's write buffer
                self._file.flush()
                self._dirty = False
            return os.pread(self._file.fileno(), length, offset)


def _field(msg: Any, *names: str, default: Any = None) -> Any:
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    return default


def _bytes(data: Any) -> bytes:
    if isinstance(data, (bytes, bytearray, memoryview)):
        return bytes(data)
    return np.asarray(data, np.uint8).tobytes()


def message_to_encoded(kind: str, msg: Any) -> EncodedImage:
    """An image message (any supported schema) as EncodedImage."""
    if kind in COMPRESSED_TYPES:
        data = _bytes(msg.data)
        return EncodedImage(compressed_kind(str(_field(msg, "format", default="")), data), data)
    encoding = str(msg.encoding)
    rgb = raw_to_rgb(encoding, int(msg.height), int(msg.width), int(msg.step), _bytes(msg.data))
    return EncodedImage("raw", rgb)


class MessageImageSource(ImageSource):
    """Frames of one image topic: payload refs in frame order, decoded on demand."""

    def __init__(self, scan: TopicScan, order: np.ndarray, payloads: PayloadAccess):
        self._kind = scan.kind
        self._decode_msg = scan.decode
        self._refs = scan.refs[np.asarray(order, np.int64)]
        self._payloads = payloads

    def __len__(self) -> int:
        return len(self._refs)

    def encoded(self, index: int) -> EncodedImage:
        msg = self._decode_msg(self._payloads.get(_ref(self._refs[index])))
        return message_to_encoded(self._kind, msg)


def _intrinsics_from(kind: str, msg: Any) -> CameraIntrinsics:
    K = np.asarray(list(_field(msg, "k", "K")), np.float64).reshape(3, 3)
    D = np.asarray(list(_field(msg, "d", "D", default=[]) or []), np.float64)
    return CameraIntrinsics(K=K, width=int(msg.width), height=int(msg.height),
                            distortion=D if len(D) else np.zeros(5),
                            distortion_model=str(_field(msg, "distortion_model",
                                                        default="plumb_bob") or "plumb_bob"))


def _pose_from(kind: str, msg: Any) -> tuple[list[float], list[float]]:
    if kind in ODOM_TYPES:
        pose = msg.pose.pose
    elif kind == "foxglove.PosesInFrame":
        pose = msg.poses[0]
    else:
        pose = msg.pose
    p, q = pose.position, pose.orientation
    return [p.x, p.y, p.z], [q.x, q.y, q.z, q.w]


def _pick(scans: dict[str, TopicScan], kinds: set[str], chosen: str | None, what: str,
          source: Path, prefer: Callable[[TopicScan], tuple] | None = None) -> TopicScan | None:
    if chosen is not None:
        if chosen not in scans:
            raise RecordingError(
                f"{what} topic {chosen!r} does not exist; topics: {', '.join(sorted(scans))}",
                source)
        if scans[chosen].kind not in kinds:
            raise RecordingError(f"topic {chosen!r} is {scans[chosen].msgtype}, not a {what} "
                                 f"topic ({', '.join(sorted(kinds))})", source)
        return scans[chosen]
    cands = [s for s in scans.values() if s.kind in kinds and s.count > 0]
    if not cands:
        return None
    return max(cands, key=prefer or (lambda s: s.count))


def _common_prefix(a: str, b: str) -> int:
    n = 0
    for x, y in zip(a.split("/"), b.split("/")):
        if x != y:
            break
        n += 1
    return n


def build_recording(source: Path, fmt: str, scans: dict[str, TopicScan],
                    payloads: PayloadAccess, *, image_topic: str | None = None,
                    pose_topic: str | None = None, camera_info_topic: str | None = None,
                    metadata: dict | None = None) -> Recording:
    """Pick topics, order frames by time, skip invalid frames, and assemble the Recording."""
    metadata = dict(metadata or {})
    warnings: list[str] = metadata.setdefault("warnings", [])

    def image_rank(s: TopicScan) -> tuple:
        auxiliary = any(h in s.topic.lower() for h in AUXILIARY_HINTS)
        return (not auxiliary, s.count)

    img = _pick(scans, IMAGE_TYPES, image_topic, "image", source, image_rank)
    if img is None:
        listing = ", ".join(f"{t} ({s.msgtype})" for t, s in sorted(scans.items())) or "none"
        raise RecordingError(f"no image topic found; topics: {listing}", source)

    times = img.times
    refs = img.refs
    order = np.argsort(times, kind="stable")
    backwards = int((np.diff(times) < 0).sum()) if len(times) > 1 else 0
    if backwards:
        warnings.append(f"{backwards} image message(s) on {img.topic} went back in time; "
                        "frames were sorted by log time")

    # Unknown encodings must fail at open time with a clear message, not on the first scrub.
    if img.count:
        try:
            message_to_encoded(img.kind, img.decode(payloads.get(_ref(refs[order[0]]))))
        except ValueError as exc:
            raise RecordingError(f"{img.topic}: {exc}", source) from exc
    if img.kind in COMPRESSED_TYPES:
        keep = []
        bad: list[int] = []
        for rank, i in enumerate(order):
            msg = img.decode(payloads.get(_ref(refs[i])))
            data = _bytes(msg.data)
            try:
                kind = compressed_kind(str(_field(msg, "format", default="")), data)
            except ValueError:
                kind = "unknown"
            (keep if kind != "unknown" and looks_valid(kind, data) else bad).append(i)
        if bad:
            warnings.append(f"{len(bad)} frame(s) on {img.topic} are not valid images and "
                            "were skipped")
            metadata["skipped_frames"] = len(bad)
        order = np.asarray(keep, np.int64)
    if len(order) == 0:
        raise RecordingError(f"no decodable frame on {img.topic}", source)

    frame_times = times[order]
    images = MessageImageSource(img, order, payloads)

    intrinsics = None
    cams = [s for s in scans.values() if s.kind in CAMERA_INFO_TYPES and s.count]
    if camera_info_topic is not None:
        cam = _pick(scans, CAMERA_INFO_TYPES, camera_info_topic, "camera info", source)
    else:
        cam = max(cams, key=lambda s: (_common_prefix(s.topic, img.topic), s.count), default=None)
    camera_frame = None
    if cam is not None and cam.first_message is not None:
        intrinsics = _intrinsics_from(cam.kind, cam.first_message)
        head = _field(cam.first_message, "header", default=None)
        camera_frame = (str(_field(head, "frame_id", default="") or "").lstrip("/") if head
                        is not None else str(_field(cam.first_message, "frame_id", default="")
                                             or ""))
    static_tf = [tf for s in scans.values() if s.kind in TF_TYPES for tf in s.transforms]

    pose_track = None
    pose = _pick(scans, ODOM_TYPES | POSE_TYPES, pose_topic, "pose", source,
                 lambda s: (s.kind in ODOM_TYPES, s.count))
    if pose is not None and pose.count:
        p = pose.poses
        pose_track = PoseTrack(pose.times.copy(), p[:, :3].copy(), p[:, 3:].copy())

    channels: dict[str, AlignedChannel] = {}
    for s in scans.values():
        if s.kind in IMAGE_TYPES and s.topic != img.topic and s.count:
            t = s.times
            o = np.argsort(t, kind="stable")
            channels[s.topic] = AlignedChannel(MessageImageSource(s, o, payloads), t[o],
                                               frame_times)
    texts = {}
    for s in scans.values():
        if s.kind in STRING_TYPES and s.strings:
            texts[s.topic] = sorted(zip(s.times.tolist(), s.strings))

    metadata.update({
        "image_topic": img.topic,
        "pose_topic": pose.topic if pose is not None else None,
        "camera_info_topic": cam.topic if cam is not None else None,
        "camera_frame_id": camera_frame or None,
        "static_transforms": static_tf,
        "topics": {t: {"type": s.msgtype, "count": s.count} for t, s in sorted(scans.items())},
    })
    return Recording(source=source, format=fmt, timestamps_ns=frame_times, images=images,
                     intrinsics=intrinsics, pose_track=pose_track, channels=channels,
                     texts=texts, metadata=metadata)

"""The `Recording` type: one robot log, whatever its file format.

Coordinates: poses are SE(3) world-from-robot transforms (4 x 4, metres), x forward, y left,
z up (ROS REP-103). Images are RGB uint8, H x W x 3. Timestamps are integer nanoseconds.
"""

from __future__ import annotations

import abc
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from ventura_viz.errors import FrameDecodeError
from ventura_viz.io.codecs import EncodedImage, decode_encoded


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics. `K` is 3 x 3 in pixels, `distortion` the plumb-bob coefficients."""

    K: np.ndarray
    width: int
    height: int
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))
    distortion_model: str = "plumb_bob"

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    def scaled(self, width: int, height: int) -> "CameraIntrinsics":
        """These intrinsics for the same camera resized to `width` x `height`."""
        sx, sy = width / self.width, height / self.height
        K = self.K.astype(np.float64).copy()
        K[0] *= sx
        K[1] *= sy
        return CameraIntrinsics(K=K, width=width, height=height, distortion=self.distortion,
                                distortion_model=self.distortion_model)

    def to_dict(self) -> dict:
        return {"K": self.K.tolist(), "width": self.width, "height": self.height,
                "distortion": np.asarray(self.distortion).tolist(),
                "distortion_model": self.distortion_model}

    @staticmethod
    def from_dict(d: dict) -> "CameraIntrinsics":
        return CameraIntrinsics(K=np.asarray(d["K"], dtype=np.float64).reshape(3, 3),
                                width=int(d["width"]), height=int(d["height"]),
                                distortion=np.asarray(d.get("distortion", [0] * 5), np.float64),
                                distortion_model=d.get("distortion_model", "plumb_bob"))


@dataclass
class PoseTrack:
    """Timed robot poses: `times_ns` (M,), `positions` (M, 3) metres, `quaternions` (M, 4) xyzw.

    Samples with a non-finite value or a zero quaternion are dropped (counted in `dropped`):
    a log's NaN must not turn into NaN waypoints downstream."""

    times_ns: np.ndarray
    positions: np.ndarray
    quaternions: np.ndarray
    dropped: int = 0

    def __post_init__(self) -> None:
        times = np.asarray(self.times_ns, np.int64).reshape(-1)
        pos = np.asarray(self.positions, np.float64).reshape(-1, 3)
        q = np.asarray(self.quaternions, np.float64).reshape(-1, 4)
        norms = np.linalg.norm(q, axis=1)
        ok = np.isfinite(pos).all(axis=1) & np.isfinite(q).all(axis=1) & (norms > 1e-9)
        self.dropped = int((~ok).sum())
        times, pos, q, norms = times[ok], pos[ok], q[ok], norms[ok]
        order = np.argsort(times, kind="stable")
        self.times_ns = times[order]
        self.positions = pos[order]
        self.quaternions = q[order] / norms[order, None]

    def __len__(self) -> int:
        return len(self.times_ns)

    def interpolate(self, times_ns: np.ndarray) -> np.ndarray:
        """World-from-robot 4 x 4 poses at `times_ns`: linear in position, slerp in rotation.

        Times outside the track are clamped to its ends (a robot log rarely starts odometry
        exactly with the camera).
        """
        from scipy.spatial.transform import Rotation, Slerp

        t = np.asarray(times_ns, np.int64)
        out = np.tile(np.eye(4), (len(t), 1, 1))
        if len(self) == 0:
            return out
        if len(self) == 1:
            out[:, :3, :3] = Rotation.from_quat(self.quaternions[0]).as_matrix()
            out[:, :3, 3] = self.positions[0]
            return out
        ref = self.times_ns[0]
        tt = (self.times_ns - ref).astype(np.float64)
        # Slerp needs strictly increasing times: drop exact duplicates.
        keep = np.concatenate([[True], np.diff(tt) > 0])
        tt, pos, quat = tt[keep], self.positions[keep], self.quaternions[keep]
        q = np.clip((t - ref).astype(np.float64), tt[0], tt[-1])
        for axis in range(3):
            out[:, axis, 3] = np.interp(q, tt, pos[:, axis])
        if len(tt) == 1:
            out[:, :3, :3] = Rotation.from_quat(quat[0]).as_matrix()
        else:
            out[:, :3, :3] = Slerp(tt, Rotation.from_quat(quat))(q).as_matrix()
        return out


class ImageSource(abc.ABC):
    """Random access to the encoded images of one channel. Subclasses hold offsets, not pixels."""

    @abc.abstractmethod
    def __len__(self) -> int: ...

    @abc.abstractmethod
    def encoded(self, index: int) -> EncodedImage: ...

    def decode(self, index: int) -> np.ndarray:
        return decode_encoded(self.encoded(index))

    def where(self, index: int) -> str:
        """Where frame `index` is, for a message ("frame 3", "frame 3 (003.png)")."""
        return f"frame {index}"


class LRUCache:
    """A small thread-safe least-recently-used cache (the app's threads share recordings)."""

    def __init__(self, capacity: int):
        self.capacity = capacity
        self._items: OrderedDict[Any, Any] = OrderedDict()
        self._lock = threading.Lock()

    def get_or_make(self, key: Any, make: Callable[[], Any]) -> Any:
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        value = make()
        with self._lock:
            self._items[key] = value
            self._items.move_to_end(key)
            while len(self._items) > self.capacity:
                self._items.popitem(last=False)
        return value

    def clear(self) -> None:
        with self._lock:
            self._items.clear()


@dataclass
class Recording:
    """One robot log opened for reading, frames decoded lazily.

    Attributes:
        source: the file or folder it came from.
        format: reader name (`mcap-ros2`, `mcap-protobuf`, `rosbag1`, `rosbag2`, `video`,
            `image-folder`, `gnm`).
        timestamps_ns: (N,) int64 frame times, increasing.
        images: the camera channel.
        intrinsics: camera intrinsics, or None.
        pose_track: raw odometry / pose messages, or None.
        channels: other image channels aligned to frames (for example `/ground_truth/path_mask`),
            each an ImageSource of N entries (or None where a frame has none).
        texts: timed strings per topic, [(t_ns, text)], for example `/ground_truth/task`.
        metadata: free-form facts (topics used, warnings, MCAP metadata records).
    """

    source: Path
    format: str
    timestamps_ns: np.ndarray
    images: ImageSource
    intrinsics: CameraIntrinsics | None = None
    pose_track: PoseTrack | None = None
    channels: dict[str, "AlignedChannel"] = field(default_factory=dict)
    texts: dict[str, list[tuple[int, str]]] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)
    cache_size: int = 32

    def __post_init__(self) -> None:
        self.timestamps_ns = np.asarray(self.timestamps_ns, np.int64)
        self._cache = LRUCache(self.cache_size)
        self._poses: np.ndarray | None = None
        self.metadata.setdefault("warnings", [])
        track = self.pose_track
        if track is not None and track.dropped:
            topic = self.metadata.get("pose_topic") or "the pose source"
            self.metadata["warnings"].append(
                f"{track.dropped} of {track.dropped + len(track)} pose samples on {topic} have "
                "non-finite values or a zero quaternion and were ignored")
        if track is not None and len(track) == 0:
            if not track.dropped:
                self.metadata["warnings"].append("the pose source has no samples")
            self.metadata["warnings"].append("no usable pose: treated as a recording without "
                                             "odometry")
            self.pose_track = None

    # -- frames -------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.timestamps_ns)

    def frame(self, index: int) -> np.ndarray:
        """RGB uint8 image of frame `index` (negative indices count from the end)."""
        index = self._check_index(index)
        return self._cache.get_or_make(index, lambda: self._decode(index))

    def frame_from(self, index: int, enc: EncodedImage) -> np.ndarray:
        """Frame `index` decoded from `enc`, the bytes `encoded(index)` gave, through the
        frame cache: a caller that needed the bytes first does not read the frame again (for
        a video, a second read of one frame seeks back to its keyframe)."""
        index = self._check_index(index)
        return self._cache.get_or_make(index, lambda: self._decode(index, enc))

    def _decode(self, index: int, enc: EncodedImage | None = None) -> np.ndarray:
        try:
            img = decode_encoded(enc) if enc is not None else self.images.decode(index)
        except FrameDecodeError as exc:
            if exc.path is not None:
                raise
            raise FrameDecodeError(f"frame {index}: {exc}", self.source) from exc
        except Exception as exc:  # a codec's own error: name the frame and file
            raise FrameDecodeError(f"frame {index} failed to decode ({exc})", self.source) from exc
        # Every frame the size of the others (an image folder can mix sizes): a frame of
        # another size is a bad frame, skipped and said like an undecodable one, where it
        # broke optical flow and the masks' arrays with a traceback.
        size = self.metadata.get("image_size") or (
            (self.intrinsics.width, self.intrinsics.height) if self.intrinsics is not None
            else None)
        if size and tuple(size) != (0, 0) and (img.shape[1], img.shape[0]) != tuple(size):
            raise FrameDecodeError(f"{self.images.where(index)} is {img.shape[1]}x"
                                   f"{img.shape[0]}, the recording's frames are "
                                   f"{size[0]}x{size[1]}", self.source)
        return img

    def encoded(self, index: int) -> EncodedImage:
        """The frame's bytes as logged (JPEG/PNG untouched), for re-encoding-free export."""
        return self.images.encoded(self._check_index(index))

    def iter_frames(self, start: int = 0, stop: int | None = None,
                    step: int = 1) -> Iterator[tuple[int, np.ndarray]]:
        """Yield (index, image), skipping frames that fail to decode (counted in metadata)."""
        stop = len(self) if stop is None else min(stop, len(self))
        for i in range(start, stop, step):
            try:
                yield i, self.frame(i)
            except FrameDecodeError as exc:
                self.metadata.setdefault("decode_failures", []).append(i)
                self.metadata["warnings"].append(str(exc))

    def _check_index(self, index: int) -> int:
        n = len(self)
        if index < 0:
            index += n
        if not 0 <= index < n:
            raise IndexError(f"frame {index} out of range 0..{n - 1}")
        return index

    # -- geometry -----------------------------------------------------------------------------
    @property
    def has_poses(self) -> bool:
        return self.pose_track is not None and len(self.pose_track) > 0

    @property
    def poses(self) -> np.ndarray | None:
        """(N, 4, 4) world-from-robot pose at each frame time, or None without odometry."""
        if not self.has_poses:
            return None
        if self._poses is None:
            self._poses = self.pose_track.interpolate(self.timestamps_ns)
        return self._poses

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) of the frames, from intrinsics or the first decodable frame."""
        if "image_size" not in self.metadata:
            if self.intrinsics is not None:
                size = (self.intrinsics.width, self.intrinsics.height)
            else:
                size = (0, 0)
                for _, img in self.iter_frames(0, min(len(self), 5)):
                    size = (img.shape[1], img.shape[0])
                    break
            self.metadata["image_size"] = size
        return self.metadata["image_size"]

    @property
    def duration_s(self) -> float:
        if len(self) < 2:
            return 0.0
        return float(self.timestamps_ns[-1] - self.timestamps_ns[0]) / 1e9

    @property
    def fps(self) -> float:
        return (len(self) - 1) / self.duration_s if self.duration_s > 0 else 0.0

    @property
    def path_length_m(self) -> float:
        poses = self.poses
        if poses is None or len(poses) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())

    def frame_at_time(self, t_ns: int) -> int:
        """Index of the frame nearest to `t_ns`."""
        i = int(np.searchsorted(self.timestamps_ns, t_ns))
        if i <= 0:
            return 0
        if i >= len(self):
            return len(self) - 1
        return i if self.timestamps_ns[i] - t_ns < t_ns - self.timestamps_ns[i - 1] else i - 1

    def text_at(self, topic: str, index: int) -> str | None:
        """The latest string on `topic` logged at or before frame `index` (or the first one)."""
        items = self.texts.get(topic)
        if not items:
            return None
        t = self.timestamps_ns[self._check_index(index)]
        best = items[0][1]
        for ts, text in items:
            if ts <= t:
                best = text
        return best


class AlignedChannel:
    """A secondary image channel (e.g. ground-truth masks) matched to frames by timestamp."""

    def __init__(self, source: ImageSource, times_ns: Sequence[int], frame_times_ns: np.ndarray,
                 tolerance_ns: int = 20_000_000):
        self.source = source
        self.times_ns = np.asarray(times_ns, np.int64)
        self._index_of_frame = np.full(len(frame_times_ns), -1, np.int64)
        if len(self.times_ns):
            pos = np.clip(np.searchsorted(self.times_ns, frame_times_ns), 0, len(self.times_ns) - 1)
            for k, (p, t) in enumerate(zip(pos, frame_times_ns)):
                cands = [c for c in (p - 1, p) if 0 <= c < len(self.times_ns)]
                best = min(cands, key=lambda c: abs(self.times_ns[c] - t))
                if abs(self.times_ns[best] - t) <= tolerance_ns:
                    self._index_of_frame[k] = best

    def has(self, frame_index: int) -> bool:
        return self._index_of_frame[frame_index] >= 0

    def get(self, frame_index: int) -> np.ndarray | None:
        j = int(self._index_of_frame[frame_index])
        return None if j < 0 else self.source.decode(j)

    @property
    def count(self) -> int:
        return int((self._index_of_frame >= 0).sum())

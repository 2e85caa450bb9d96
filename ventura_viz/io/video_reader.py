"""Plain video files (mp4, mkv, webm, avi) through PyAV, with an optional sidecar JSON.

Sidecar (`clip.mp4.json` or `clip.json` beside the video), every key optional:
    {"intrinsics": {"K": [[fx,0,cx],[0,fy,cy],[0,0,1]], "width": W, "height": H,
                    "distortion": [k1,k2,p1,p2,k3]},
     "poses": {"t_s": [...], "position": [[x,y,z], ...], "orientation_xyzw": [[x,y,z,w], ...]},
     "start_time_ns": 0}
Pose times are seconds from the start of the video.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import numpy as np

from ventura_viz.errors import FrameDecodeError, RecordingError
from ventura_viz.io.codecs import EncodedImage
from ventura_viz.io.recording import CameraIntrinsics, ImageSource, PoseTrack, Recording

VIDEO_SUFFIXES = {".mp4", ".mkv", ".webm", ".avi", ".mov"}


class VideoSource(ImageSource):
    """Frame-accurate random access: seek to the keyframe before, decode forward. A read ahead
    of the running decoder continues it when no keyframe lies between (a seek would land no
    later), so playback, strides and filtered exports cost one decode per frame, not a seek
    and a keyframe's worth of decodes each."""

    def __init__(self, path: Path, pts: list[int], key_pts: list[int] | None = None):
        import av

        self._path = path
        self._pts = pts
        # Keyframe times, sorted; unknown (None) means only strictly sequential reads continue.
        self._key_pts = sorted(key_pts) if key_pts else None
        self._container = av.open(str(path))
        self._stream = self._container.streams.video[0]
        self._stream.thread_type = "AUTO"
        self._lock = threading.Lock()
        self._iter = None
        self._next_index = None
        self.seeks = 0   # how often a read had to seek (for tests and diagnostics)

    def __len__(self) -> int:
        return len(self._pts)

    def _frames(self):
        for packet in self._container.demux(self._stream):
            for frame in packet.decode():
                yield frame

    def encoded(self, index: int) -> EncodedImage:
        with self._lock:
            target = self._pts[index]
            if self._iter is None or not self._continues(index):
                self._container.seek(target, stream=self._stream, backward=True,
                                     any_frame=False)
                self.seeks += 1
                self._iter = self._frames()
            for frame in self._iter:
                if frame.pts is None or frame.pts < target:
                    continue
                self._next_index = index + 1
                return EncodedImage("raw", frame.to_ndarray(format="rgb24"))
            self._iter = None
            raise FrameDecodeError(f"frame {index} could not be decoded", self._path)

    def _continues(self, index: int) -> bool:
        """Whether decoding on from the running decoder reaches `index` at least as cheaply
        as a seek: it is ahead, and the last keyframe before it is not past the decoder."""
        nxt = self._next_index
        if nxt is None or index < nxt:
            return False
        if index == nxt:
            return True
        if self._key_pts is None:
            return False
        from bisect import bisect_right

        k = bisect_right(self._key_pts, self._pts[index]) - 1
        return k < 0 or self._key_pts[k] <= self._pts[nxt]


def find_sidecar(path: Path) -> Path | None:
    for cand in (path.with_name(path.name + ".json"), path.with_suffix(".json")):
        if cand.exists():
            return cand
    return None


def load_sidecar(sidecar: Path | None) -> dict[str, Any]:
    if sidecar is None:
        return {}
    try:
        data = json.loads(sidecar.read_text())
    except (OSError, ValueError) as exc:
        raise RecordingError(f"sidecar is not valid JSON ({exc})", sidecar) from exc
    if not isinstance(data, dict):
        raise RecordingError("sidecar must be a JSON object", sidecar)
    return data


def sidecar_geometry(data: dict, start_ns: int, sidecar: Path | None,
                     image_size: tuple[int, int] | None = None, images: str = "the video's"
                     ) -> tuple[CameraIntrinsics | None, PoseTrack | None]:
    """The sidecar's intrinsics and poses, checked: a camera matrix for other image sizes, or
    with a focal length that is not positive, would project every label wrongly."""
    intr = pose = None
    try:
        if "intrinsics" in data:
            intr = CameraIntrinsics.from_dict(data["intrinsics"])
            fx, fy = float(intr.K[0, 0]), float(intr.K[1, 1])
            if not np.isfinite(intr.K).all() or fx <= 0 or fy <= 0:
                raise ValueError(f"intrinsics: the focal lengths must be positive numbers "
                                 f"(fx {fx:g}, fy {fy:g})")
            if image_size is not None and (intr.width, intr.height) != tuple(image_size):
                raise ValueError(f"intrinsics are for {intr.width}x{intr.height} images, "
                                 f"{images} are {image_size[0]}x{image_size[1]}")
        if "poses" in data:
            p = data["poses"]
            t = start_ns + (np.asarray(p["t_s"], np.float64) * 1e9).astype(np.int64)
            pos = np.asarray(p["position"], np.float64).reshape(-1, 3)
            q = np.asarray(p.get("orientation_xyzw", [[0, 0, 0, 1]] * len(t)),
                           np.float64).reshape(-1, 4)
            if not (len(t) == len(pos) == len(q)):
                raise ValueError("poses: t_s, position and orientation_xyzw differ in length")
            pose = PoseTrack(t, pos, q)
    except KeyError as exc:
        raise RecordingError(f"sidecar geometry lacks the key {exc}", sidecar) from exc
    except (ValueError, TypeError) as exc:
        raise RecordingError(f"sidecar geometry is not usable ({exc})", sidecar) from exc
    return intr, pose


def read_video(path: Path, **_: Any) -> Recording:
    import av

    try:
        container = av.open(str(path))
    except Exception as exc:  # PyAV raises a family of FFmpeg errors
        # FFmpeg's own words, without its error number and the path said again (review)
        why = getattr(exc, "strerror", None) or str(exc)
        raise RecordingError(f"not a readable video ({why})", path) from exc
    with container:
        if not container.streams.video:
            raise RecordingError("no video stream", path)
        stream = container.streams.video[0]
        packets = [(p.pts, p.is_keyframe) for p in container.demux(stream)
                   if p.pts is not None and p.size]
        pts = sorted(t for t, _ in packets)
        key_pts = [t for t, key in packets if key]
        tb = float(stream.time_base)
        width, height = stream.codec_context.width, stream.codec_context.height
        codec = stream.codec_context.name
    if not pts:
        raise RecordingError("empty video: no frames", path)
    sidecar = find_sidecar(path)
    data = load_sidecar(sidecar)
    start_ns = int(data.get("start_time_ns", 0))
    times = start_ns + np.round((np.asarray(pts, np.float64) - pts[0]) * tb * 1e9).astype(np.int64)
    intr, pose = sidecar_geometry(data, start_ns, sidecar, (width, height))
    return Recording(source=path, format="video", timestamps_ns=times,
                     images=VideoSource(path, pts, key_pts), intrinsics=intr, pose_track=pose,
                     metadata={"codec": codec, "image_size": (width, height),
                               "sidecar": str(sidecar) if sidecar else None,
                               "image_topic": None, "pose_topic": None})

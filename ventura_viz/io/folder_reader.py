"""Image folders (sorted jpg/png), including the GNM layout with `traj_data.pkl`.

Frame times: a `timestamps.txt` (one time in seconds per image) if present, else the `fps` of a
`recording.json` sidecar (same keys as the video sidecar), else 4 Hz for GNM folders (their
sampling rate) and 10 Hz otherwise.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from ventura_viz.errors import RecordingError
from ventura_viz.io.codecs import EncodedImage, compressed_kind
from ventura_viz.io.recording import ImageSource, PoseTrack, Recording
from ventura_viz.io.safe_pickle import load_data_pickle
from ventura_viz.io.video_reader import load_sidecar, sidecar_geometry

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png"}


def natural_key(p: Path) -> list:
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]


def list_images(folder: Path) -> list[Path]:
    return sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES),
                  key=natural_key)


class FileImageSource(ImageSource):
    def __init__(self, files: list[Path]):
        self._files = files

    def __len__(self) -> int:
        return len(self._files)

    def where(self, index: int) -> str:
        return f"frame {index} ({self._files[index].name})"

    def encoded(self, index: int) -> EncodedImage:
        data = self._files[index].read_bytes()
        return EncodedImage(compressed_kind(self._files[index].suffix, data), data)


def yaw_to_quaternion(yaw: np.ndarray) -> np.ndarray:
    q = np.zeros((len(yaw), 4))
    q[:, 2] = np.sin(yaw / 2)
    q[:, 3] = np.cos(yaw / 2)
    return q


def read_folder(path: Path, **_: Any) -> Recording:
    files = list_images(path)
    if not files:
        raise RecordingError("folder holds no .jpg or .png images", path)
    gnm = (path / "traj_data.pkl").exists()
    sidecar = path / "recording.json"
    data = load_sidecar(sidecar if sidecar.exists() else None)
    try:
        fps = float(data.get("fps", 4.0 if gnm else 10.0))
    except (TypeError, ValueError):
        fps = float("nan")
    if not np.isfinite(fps) or fps <= 0:
        raise RecordingError(f"fps must be a positive number of frames a second, not "
                             f"{data.get('fps')!r}", sidecar)
    ts_file = path / "timestamps.txt"
    if ts_file.exists():
        try:
            secs = np.loadtxt(ts_file, dtype=np.float64, ndmin=1)
        except ValueError as exc:
            raise RecordingError(f"timestamps.txt is not a list of numbers ({exc})",
                                 ts_file) from exc
        if len(secs) != len(files):
            raise RecordingError(f"timestamps.txt has {len(secs)} lines for {len(files)} images",
                                 ts_file)
        times = (secs * 1e9).astype(np.int64)
    else:
        times = (np.arange(len(files)) * 1e9 / fps).astype(np.int64)
    start = int(data.get("start_time_ns", 0))
    times = times + start
    size = None
    if "intrinsics" in data:   # checked against the first image's size
        try:
            first = FileImageSource(files).decode(0)
        except RecordingError as exc:
            raise RecordingError(f"not a readable image ({exc})", files[0]) from exc
        size = first.shape[1], first.shape[0]
    intr, pose = sidecar_geometry(data, start, sidecar if sidecar.exists() else None, size,
                                  images=f"the folder's ({files[0].name})")
    if gnm:
        try:
            # Plain data only: a pickle from someone else must not run code here.
            traj = load_data_pickle((path / "traj_data.pkl").read_bytes())
            pos2 = np.asarray(traj["position"], np.float64).reshape(-1, 2)
            yaw = np.asarray(traj["yaw"], np.float64).reshape(-1)
        except Exception as exc:  # a pickle can fail in many ways; all mean "not GNM data"
            raise RecordingError(f"traj_data.pkl is not GNM trajectory data ({exc})",
                                 path / "traj_data.pkl") from exc
        n = min(len(pos2), len(yaw), len(files))
        if n != len(files):
            files, times = files[:n], times[:n]
        pose = PoseTrack(times[:n], np.c_[pos2[:n], np.zeros(n)], yaw_to_quaternion(yaw[:n]))
    return Recording(source=path, format="gnm" if gnm else "image-folder", timestamps_ns=times,
                     images=FileImageSource(files), intrinsics=intr, pose_track=pose,
                     metadata={"image_topic": None, "pose_topic": None})

"""Recording ingest: open any supported robot log as a `Recording`, and write ROS 2 MCAP."""

from __future__ import annotations

from pathlib import Path

from ventura_viz.errors import FrameDecodeError, RecordingError, os_error_reason
from ventura_viz.io.codecs import EncodedImage
from ventura_viz.io.recording import (
    AlignedChannel,
    CameraIntrinsics,
    PoseTrack,
    Recording,
)

__all__ = ["open_recording", "detect_format", "Recording", "CameraIntrinsics", "PoseTrack",
           "EncodedImage", "AlignedChannel", "RecordingError", "FrameDecodeError",
           "RECORDING_SUFFIXES", "expand_paths"]

RECORDING_SUFFIXES = {".mcap", ".bag", ".db3", ".mp4", ".mkv", ".webm", ".avi", ".mov"}


def detect_format(path: Path) -> str:
    """Name of the reader for `path`: mcap, rosbag, video or folder."""
    from ventura_viz.io.video_reader import VIDEO_SUFFIXES

    if path.is_dir():
        if (path / "metadata.yaml").exists() and any(path.glob("*.db3")):
            return "rosbag"
        if (path / "metadata.yaml").exists() and any(path.glob("*.mcap")):
            return "rosbag"
        return "folder"
    suffix = path.suffix.lower()
    if suffix == ".mcap":
        return "mcap"
    if suffix in (".bag", ".db3"):
        return "rosbag"
    if suffix in VIDEO_SUFFIXES:
        return "video"
    with open(path, "rb") as f:
        head = f.read(8)
    if head.startswith(b"\x89MCAP"):
        return "mcap"
    if head.startswith(b"#ROSBAG"):
        return "rosbag"
    raise RecordingError("not a recording: expected MCAP, ROS bag, video or an image folder",
                         path)


def open_recording(path: str | Path, *, image_topic: str | None = None,
                   pose_topic: str | None = None,
                   camera_info_topic: str | None = None) -> Recording:
    """Open a robot log. Topics are auto-detected unless given.

    Args:
        path: an .mcap, .bag, ROS 2 bag (.db3 or its folder), video, or image folder.
        image_topic: camera topic to use (default: the image topic with most messages).
        pose_topic: odometry / pose topic (default: an Odometry topic, else a pose topic).
        camera_info_topic: intrinsics topic (default: the one matching the image topic).

    Raises:
        RecordingError: the path is missing, not a recording, or has no usable frames.
    """
    path = Path(path)
    check_readable(path)
    try:
        return _open(path, dict(image_topic=image_topic, pose_topic=pose_topic,
                                camera_info_topic=camera_info_topic))
    except OSError as exc:  # unreadable, vanished, too long a name: one line, with the file
        raise RecordingError(f"cannot read it ({os_error_reason(exc)})",
                             exc.filename or path) from exc


def check_readable(path: Path) -> None:
    """Raise RecordingError unless `path` is an existing regular file or folder (a FIFO or a
    device would block or never end)."""
    import stat

    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise RecordingError("no such file or folder", path) from None
    except OSError as exc:
        raise RecordingError(f"cannot read it ({os_error_reason(exc)})", path) from exc
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        raise RecordingError("not a regular file or folder (a pipe or device?)", path)


def _open(path: Path, topics: dict) -> Recording:
    fmt = detect_format(path)
    if fmt == "mcap":
        from ventura_viz.io.mcap_reader import read_mcap

        return read_mcap(path, **topics)
    if fmt == "rosbag":
        from ventura_viz.io.rosbag_reader import read_rosbag

        return read_rosbag(path, **topics)
    if any(topics.values()):  # videos and image folders have one camera and no topics
        chosen = ", ".join(f"--{k.replace('_', '-')} {v}" for k, v in topics.items() if v)
        raise RecordingError(f"a {fmt} has no topics to choose from ({chosen}); topics apply "
                             "to MCAP files and ROS bags", path)
    if fmt == "video":
        from ventura_viz.io.video_reader import read_video

        return read_video(path)
    from ventura_viz.io.folder_reader import read_folder

    return read_folder(path)


def expand_paths(paths: list[str | Path]) -> list[Path]:
    """Recordings named by `paths`; a folder that is not itself a recording is searched."""
    out: list[Path] = []
    for p in map(Path, paths):
        check_readable(p)
        try:
            searched = p.is_dir() and detect_format(p) == "folder" and not any(
                q.suffix.lower() in {".jpg", ".jpeg", ".png"} for q in p.iterdir())
            if searched:
                found = sorted(q for q in p.iterdir()
                               if q.suffix.lower() in RECORDING_SUFFIXES or
                               (q.is_dir() and (q / "metadata.yaml").exists()))
        except OSError as exc:
            raise RecordingError(f"cannot list it ({os_error_reason(exc)})", p) from exc
        if not searched:
            out.append(p)
        elif not found:
            raise RecordingError("folder holds no recordings (.mcap, .bag, .db3, video) and no "
                                 "images", p)
        else:
            out.extend(found)
    return out

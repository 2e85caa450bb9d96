"""ROS 1 `.bag` and ROS 2 bag (`.db3` in a bag folder) reading through rosbags."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ventura_viz.errors import RecordingError
from ventura_viz.io.messages import SpillFile, TopicScan, build_recording, is_small_type
from ventura_viz.io.recording import Recording


def bag_root(path: Path) -> Path:
    """rosbags opens ROS 2 bags by folder: a `.db3` file stands for its folder."""
    if path.suffix == ".db3":
        return path.parent
    return path


def read_rosbag(path: Path, **topics: Any) -> Recording:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    root = bag_root(path)
    default_store = get_typestore(Stores.ROS2_HUMBLE)
    try:
        reader = AnyReader([root], default_typestore=default_store)
        reader.open()
    except Exception as exc:  # rosbags raises its own error types per format
        raise RecordingError(f"cannot read bag ({exc})", path) from exc
    try:
        scans: dict[str, TopicScan] = {}
        spill = SpillFile()
        conns = {}
        # Image payloads are deserialised later, after the reader is closed (which drops its
        # type store): keep the store and pick the ROS 1 or ROS 2 deserialiser now.
        store = reader.typestore
        deserialize = store.deserialize_cdr if reader.is2 else store.deserialize_ros1
        for c in reader.connections:
            conns[c.id] = scans.setdefault(
                c.topic, TopicScan(c.topic, c.msgtype,
                                   (lambda raw, t=c.msgtype: deserialize(raw, t))))
        small = [c for c in reader.connections if is_small_type(c.msgtype)]
        for conn, t_ns, raw in reader.messages(connections=reader.connections):
            s = conns[conn.id]
            if conn in small:
                s.add_small(t_ns, raw)  # decoded with the scan's deserialiser, as needed
            else:
                s.add_ref(t_ns, spill.add(bytes(raw)))
        fmt = "rosbag1" if path.suffix == ".bag" else "rosbag2"
        return build_recording(path, fmt, scans, spill, **topics)
    finally:
        reader.close()

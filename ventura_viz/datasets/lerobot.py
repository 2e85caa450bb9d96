"""LeRobot v3.0 dataset export (`export --format lerobot`).

One episode per recording, in the layout of LeRobot's `CODEBASE_VERSION = "v3.0"`:

    meta/info.json        schema, fps, path templates, totals
    meta/stats.json       min / max / mean / std / count per feature
    meta/tasks.parquet    instruction -> task_index (the DataFrame index is the task text)
    meta/episodes/chunk-000/file-000.parquet   per episode: length, tasks, row and video spans
    data/chunk-000/file-000.parquet            per frame: action (the waypoints), the path mask
                                               (PNG, an `image` feature), indices, timestamp
    videos/observation.images.camera/chunk-000/file-000.mp4   every episode's frames (H.264)

Features: `observation.images.camera` (video), `observation.path_mask` (image, the label mask),
`action` (the 8 waypoints x, y, z in the robot frame, flattened), `observation.timestamp_ns`
(the frame's time in its log), and LeRobot's own `timestamp`, `frame_index`, `episode_index`,
`index`, `task_index`. A LeRobot dataset has one frame rate and one image size; exported frames
are numbered consecutively, so a `--stride` or review filter changes the frame rate that
`timestamp` implies (recorded in info.json as `fps`: the recording's rate / stride).

LeRobot's own loader cannot be imported beside this project's torch (it needs torchvision, see
docs), so `validate` checks the files against that schema itself: every path template, every
column, row spans, video frame counts, decodable masks.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ventura_viz.errors import VenturaError

CODEBASE_VERSION = "v3.0"
CHUNK_SIZE = 1000
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INFO_PATH, STATS_PATH, TASKS_PATH = "meta/info.json", "meta/stats.json", "meta/tasks.parquet"
CAMERA = "observation.images.camera"
MASK = "observation.path_mask"
DEFAULT_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def _features(width: int, height: int, fps: int, n_values: int) -> dict:
    hw = ["height", "width", "channels"]
    per = ("x", "y", "z")   # WaypointSpec: x, y, z in the robot frame
    return {
        CAMERA: {"dtype": "video", "shape": [height, width, 3], "names": hw,
                 "info": {"video.height": height, "video.width": width, "video.codec": "h264",
                          "video.pix_fmt": "yuv420p", "video.is_depth_map": False,
                          "video.fps": fps, "video.channels": 3, "has_audio": False}},
        MASK: {"dtype": "image", "shape": [height, width, 1], "names": hw},
        "action": {"dtype": "float32", "shape": [n_values],
                   "names": [f"waypoint_{i // 3}_{per[i % 3]}" for i in range(n_values)]},
        "observation.timestamp_ns": {"dtype": "int64", "shape": [1], "names": None},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }


def _stats(values: np.ndarray) -> dict:
    v = np.asarray(values, np.float64)
    v = v.reshape(len(v), -1)
    return {"min": np.nanmin(v, 0).tolist(), "max": np.nanmax(v, 0).tolist(),
            "mean": np.nanmean(v, 0).tolist(), "std": np.nanstd(v, 0).tolist(),
            "count": [int(len(v))]}


def _finite(tree):
    """JSON has no NaN: a statistic that is not a number is written as null."""
    if isinstance(tree, dict):
        return {k: _finite(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_finite(v) for v in tree]
    if isinstance(tree, float) and not np.isfinite(tree):
        return None
    return tree


def _image_stats(sums: np.ndarray, squares: np.ndarray, lo, hi, n: int) -> dict:
    """Per channel, values in [0, 1], shaped (C, 1, 1) as LeRobot stores image statistics."""
    mean = sums / max(n, 1)
    std = np.sqrt(np.maximum(squares / max(n, 1) - mean ** 2, 0))
    shape = lambda a: np.asarray(a, np.float64).reshape(-1, 1, 1).tolist()  # noqa: E731
    return {"min": shape(lo), "max": shape(hi), "mean": shape(mean), "std": shape(std),
            "count": [int(n)]}


def lerobot_fps(fps: float, stride: int, recording: str) -> int:
    """The dataset's frame rate: a LeRobot dataset has a whole number of frames per second,
    and its `timestamp`s are frame / fps, so a stride that gives a fractional rate would
    misstate every time (10 fps with --stride 4 is 2.5 fps, not 2)."""
    rate = fps / stride
    whole = max(1, int(round(rate)))
    if abs(rate - whole) > 0.05 * rate:
        good = [k for k in range(1, int(fps) + 1)
                if abs(fps / k - round(fps / k)) <= 0.05 * fps / k]
        raise VenturaError(f"LeRobot export: {recording} runs at {fps:g} fps; --stride {stride} "
                           f"gives {rate:.3g} fps and a LeRobot dataset needs a whole number "
                           f"of frames per second (strides that do: "
                           f"{', '.join(map(str, good[:8]))})")
    return whole


def check_recordings(rows, stride: int) -> None:
    """Refuse, before anything is encoded, what one LeRobot dataset cannot hold: recordings
    (RecordingRows, those with frames to export) of different frame rates or image sizes, and
    an odd width or height (H.264)."""
    first = None
    for row in rows:
        first = _check_fits(row.name, lerobot_fps(row.fps or 10.0, stride, row.name),
                            (row.width, row.height), first)


def _check_fits(name: str, fps: int, size: tuple[int, int], first: tuple | None) -> tuple:
    """Raise unless a recording (`fps`, `size`) fits the dataset begun by `first` (its name,
    fps and size; None for the first one). Returns `first`, or this one when it is first."""
    if size[0] % 2 or size[1] % 2:
        raise VenturaError(f"LeRobot export: {name} is {size[0]}x{size[1]}; H.264 video needs "
                           "an even width and height (the other formats take it as it is)")
    if first is None:
        return name, fps, size
    if fps != first[1]:
        raise VenturaError(f"LeRobot export: {name} runs at {fps} fps, {first[0]} at "
                           f"{first[1]}; a LeRobot dataset has one frame rate (export them "
                           "apart with --recordings)")
    if size != first[2]:
        raise VenturaError(f"LeRobot export: {name} is {size[0]}x{size[1]}, {first[0]} "
                           f"{first[2][0]}x{first[2][1]}; a LeRobot dataset has one image size "
                           "(export them apart with --recordings)")
    return first


def episode_splits(episodes: list[dict]) -> dict[str, str]:
    """info.json's `splits`: each split as a range of episode indices, "start:end". The
    episodes come ordered by split (`collect_samples(order_by_split=True)`), so each is one
    range; a split that would not be is refused rather than misstated."""
    out: dict[str, str] = {}
    for ep in episodes:
        split = ep.get("split") or "train"
        if split in out:
            start, end = map(int, out[split].split(":"))
            if end != ep["episode_index"]:
                raise VenturaError(f"LeRobot export: the {split} episodes are not contiguous")
            out[split] = f"{start}:{ep['episode_index'] + 1}"
        else:
            out[split] = f"{ep['episode_index']}:{ep['episode_index'] + 1}"
    return out


def write_lerobot(root: Path, items, spec, stride: int = 1,
                  robot_type: str | None = None) -> list:
    """Write `items` ((Sample, recording, StoredMask) in recording order, as
    `collect_samples` yields them) as a LeRobot v3.0 dataset under `root`. Returns the samples
    written."""
    import av
    import pyarrow as pa
    import pyarrow.parquet as pq

    data_file = root / DATA_PATH.format(chunk_index=0, file_index=0)
    video_file = root / VIDEO_PATH.format(video_key=CAMERA, chunk_index=0, file_index=0)
    data_file.parent.mkdir(parents=True)
    video_file.parent.mkdir(parents=True)
    samples, episodes, tasks = [], [], {}
    writer = container = stream = None
    size = fps = None
    actions, times = [], []
    cam = [np.zeros(3), np.zeros(3), np.full(3, np.inf), np.full(3, -np.inf), 0]
    msk = [np.zeros(1), np.zeros(1), np.full(1, np.inf), np.full(1, -np.inf), 0]
    index = 0
    first = None         # (name, fps, size) of the dataset's first recording
    current = None       # (recording id, episode dict)
    rows: list[dict] = []
    schema = pa.schema([
        ("action", pa.list_(pa.float32())),
        (MASK, pa.struct([("bytes", pa.binary()), ("path", pa.string())])),
        ("observation.timestamp_ns", pa.int64()), ("timestamp", pa.float32()),
        ("frame_index", pa.int64()), ("episode_index", pa.int64()), ("index", pa.int64()),
        ("task_index", pa.int64())])

    def flush_rows() -> None:
        if rows:
            writer.write_table(pa.Table.from_pylist(rows, schema=schema))
            rows.clear()

    try:
        for s, rec, mask in items:
            if current is None or current[0] != s.recording_id:   # each recording once
                first = _check_fits(s.recording, lerobot_fps(rec.fps or 10.0, stride,
                                                             s.recording),
                                    (s.width, s.height), first)
            if size is None:
                size, fps = first[2], first[1]
                writer = pq.ParquetWriter(data_file, schema)
                container = av.open(str(video_file), "w")
                stream = container.add_stream("libx264", rate=fps)
                stream.width, stream.height, stream.pix_fmt = s.width, s.height, "yuv420p"
                stream.options = {"g": "2", "crf": "18"}   # short GOP: cheap random access
            if current is None or current[0] != s.recording_id:
                if current is not None:
                    flush_rows()
                current = (s.recording_id, {
                    "episode_index": len(episodes), "tasks": [], "length": 0,
                    "dataset_from_index": index, "recording": s.recording,
                    "split": s.split})
                episodes.append(current[1])
            ep = current[1]
            task = s.caption or "(no instruction)"
            if task not in tasks:
                tasks[task] = len(tasks)
            if task not in ep["tasks"]:
                ep["tasks"].append(task)
            image = rec.frame(s.frame)
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
            frame.pts = index
            for packet in stream.encode(frame):
                container.mux(packet)
            small = image[::4, ::4].reshape(-1, 3) / 255.0   # statistics on a subsample
            cam[0] += small.sum(0)
            cam[1] += (small ** 2).sum(0)
            cam[2] = np.minimum(cam[2], small.min(0))
            cam[3] = np.maximum(cam[3], small.max(0))
            cam[4] += len(small)
            m = mask.array.astype(np.float64)
            msk[0] += m.sum()
            msk[1] += (m ** 2).sum()
            msk[2] = np.minimum(msk[2], m.min())
            msk[3] = np.maximum(msk[3], m.max())
            msk[4] += m.size
            action = np.asarray(s.waypoints, np.float32)
            rows.append({"action": action.tolist(),
                         MASK: {"bytes": mask.png, "path": None},
                         "observation.timestamp_ns": int(s.timestamp_ns),
                         "timestamp": float(ep["length"] / fps), "frame_index": ep["length"],
                         "episode_index": ep["episode_index"], "index": index,
                         "task_index": tasks[task]})
            actions.append(action)
            times.append((ep["length"] / fps, ep["length"], ep["episode_index"], index,
                          tasks[task]))
            ep["length"] += 1
            index += 1
            samples.append(s)
            if len(rows) >= 500:
                flush_rows()
        if writer is None:
            return []
        flush_rows()
        for packet in stream.encode():
            container.mux(packet)
    finally:
        if writer is not None:
            writer.close()
        if container is not None:
            container.close()
    start = 0.0
    for ep in episodes:
        ep["dataset_to_index"] = ep["dataset_from_index"] + ep["length"]
        ep["data/chunk_index"], ep["data/file_index"] = 0, 0
        ep[f"videos/{CAMERA}/chunk_index"], ep[f"videos/{CAMERA}/file_index"] = 0, 0
        ep[f"videos/{CAMERA}/from_timestamp"] = start
        start += ep["length"] / fps
        ep[f"videos/{CAMERA}/to_timestamp"] = start
        ep["meta/episodes/chunk_index"], ep["meta/episodes/file_index"] = 0, 0
    ep_file = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    ep_file.parent.mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(episodes), ep_file)
    task_table = pa.table({"task_index": pa.array(list(tasks.values()), pa.int64()),
                           "__index_level_0__": pa.array(list(tasks), pa.string())})
    # What pandas writes for a DataFrame indexed by task (LeRobot reads it with pandas).
    pandas_meta = {"index_columns": ["__index_level_0__"], "column_indexes": [],
                   "columns": [{"name": "task_index", "field_name": "task_index",
                                "pandas_type": "int64", "numpy_type": "int64",
                                "metadata": None},
                               {"name": None, "field_name": "__index_level_0__",
                                "pandas_type": "unicode", "numpy_type": "object",
                                "metadata": None}],
                   "creator": {"library": "pyarrow", "version": pa.__version__},
                   "pandas_version": "2.2.0"}
    task_table = task_table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta)})
    pq.write_table(task_table, root / TASKS_PATH)
    t = np.asarray(times, np.float64)
    stats = {"action": _stats(np.stack(actions)),
             CAMERA: _image_stats(cam[0], cam[1], cam[2], cam[3], cam[4]),
             MASK: _image_stats(msk[0], msk[1], msk[2], msk[3], msk[4])}
    for k, name in enumerate(DEFAULT_FEATURES):
        stats[name] = _stats(t[:, k])
    (root / STATS_PATH).write_text(json.dumps(_finite(stats), indent=1, allow_nan=False))
    info = {"codebase_version": CODEBASE_VERSION, "robot_type": robot_type,
            "total_episodes": len(episodes), "total_frames": index, "total_tasks": len(tasks),
            "chunks_size": CHUNK_SIZE, "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200, "fps": fps,
            "splits": episode_splits(episodes), "data_path": DATA_PATH,
            "video_path": VIDEO_PATH,
            "features": _features(size[0], size[1], fps, len(actions[0])),
            "waypoints": spec.to_dict()}
    (root / INFO_PATH).write_text(json.dumps(info, indent=1))
    return samples


def validate(root: Path, expected: int) -> None:
    """Check an export against LeRobot v3.0's schema; raise VenturaError on any mismatch."""
    import av
    import pyarrow.parquet as pq

    from ventura_viz.store.label_store import decode_mask

    def fail(what: str) -> None:
        raise VenturaError(f"LeRobot export check: {what}", root)

    try:
        info = json.loads((root / INFO_PATH).read_text())
    except (OSError, ValueError) as exc:
        fail(f"{INFO_PATH} unreadable ({exc})")
    for key in ("codebase_version", "robot_type", "total_episodes", "total_frames",
                "total_tasks", "chunks_size", "data_files_size_in_mb", "video_files_size_in_mb",
                "fps", "splits", "data_path", "video_path", "features"):
        if key not in info:
            fail(f"info.json lacks {key!r}")
    if info["codebase_version"] != CODEBASE_VERSION:
        fail(f"codebase_version {info['codebase_version']!r}")
    feats = info["features"]
    for name in DEFAULT_FEATURES:
        if name not in feats:
            fail(f"feature {name!r} missing")
    data = pq.read_table(root / info["data_path"].format(chunk_index=0, file_index=0))
    if data.num_rows != expected or info["total_frames"] != expected:
        fail(f"{data.num_rows} frames (info: {info['total_frames']}), expected {expected}")
    cols = set(data.column_names)
    for name, ft in feats.items():
        if ft["dtype"] != "video" and name not in cols:
            fail(f"data has no column {name!r}")
    if data.column("index").to_pylist() != list(range(expected)):
        fail("`index` is not 0 .. N-1")
    eps = pq.read_table(root / EPISODES_PATH.format(chunk_index=0, file_index=0)).to_pylist()
    if len(eps) != info["total_episodes"]:
        fail(f"{len(eps)} episodes, info says {info['total_episodes']}")
    covered = []
    for split, span in info["splits"].items():
        try:
            a, b = map(int, str(span).split(":"))
        except ValueError:
            fail(f"split {split!r} is {span!r}, not 'start:end'")
        covered += range(a, b)
    if sorted(covered) != list(range(len(eps))):
        fail(f"the splits {info['splits']} do not cover the {len(eps)} episodes once each")
    ep_col = data.column("episode_index").to_pylist()
    fi_col = data.column("frame_index").to_pylist()
    for ep in eps:
        a, b = ep["dataset_from_index"], ep["dataset_to_index"]
        if b - a != ep["length"] or set(ep_col[a:b]) != {ep["episode_index"]} or \
                fi_col[a:b] != list(range(ep["length"])):
            fail(f"episode {ep['episode_index']}: rows {a}..{b} do not match its length "
                 f"{ep['length']}")
    tasks = pq.read_table(root / TASKS_PATH)
    if not set(data.column("task_index").to_pylist()) <= set(
            tasks.column("task_index").to_pylist()):
        fail("a task_index has no task")
    for name, ft in feats.items():
        if ft["dtype"] != "video":
            continue
        path = root / info["video_path"].format(video_key=name, chunk_index=0, file_index=0)
        try:
            with av.open(str(path)) as c:
                n = sum(1 for _ in c.decode(video=0))
        except (OSError, av.error.FFmpegError) as exc:
            fail(f"video {path.name} unreadable ({exc})")
        if n != expected:
            fail(f"video {name} has {n} frames, expected {expected}")
        last = eps[-1][f"videos/{name}/to_timestamp"] if eps else 0
        if abs(last - expected / info["fps"]) > 1e-6:
            fail(f"video spans end at {last} s, not {expected / info['fps']} s")
    masks = data.column(MASK).to_pylist()
    for k in (0, len(masks) // 2, len(masks) - 1):
        if decode_mask(masks[k]["bytes"]) is None:
            fail(f"mask of row {k} does not decode")

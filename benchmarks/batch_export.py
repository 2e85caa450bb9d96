"""Batch export: a workspace of video recordings (H.264 mp4 + sidecar, the source whose frames
must be re-encoded) exported as the ventura format serially (`export`, the default), in two
worker processes (`export --jobs 2`) and on a local 2-worker Ray cluster (`export --ray
--jobs 2`), in the same run, each as the CLI a user runs (process start and, for Ray, the
cluster's start-up included). Keys: serial_s, jobs_s, ray_s, ratio_jobs_to_serial,
ratio_ray_to_serial, outputs_identical (every image, mask and samples.parquet byte-equal to the
serial export's), frames (exported); read_stride3_s against read_stride3_s_seek_per_gap:
decoding every third frame of each video (what `export --stride 3` reads) with the video
reader as it is and as it was (a seek for every read that was not the very next frame),
ratio_read_stride3_to_seek_per_gap; peak_rss_mb_* (the largest of the export process and
the worker processes it waited for, as the kernel reports it for the finished command).

The videos are sample-world episodes rendered at --width x --height (`ventura-viz sample`,
seed --seed) and written with libx264's default settings; they are labelled once with the
default labeller before the timed runs.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import emit  # noqa: E402


def cli(*args) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("ventura-viz")
    proc = subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"ventura-viz {' '.join(map(str, args))} failed:\n{proc.stderr[-3000:]}")
    return proc


def timed_export(ws: Path, out: Path, *extra) -> tuple[float, float]:
    """Wall seconds and peak RSS (MB) of the command: its process, or the largest of the
    processes it waited for (wait4's accounting, as /usr/bin/time reports it)."""
    import os

    exe = Path(sys.executable).with_name("ventura-viz")
    t0 = time.perf_counter()
    proc = subprocess.Popen([str(exe), "export", "-w", str(ws), "--out", str(out),
                             "--status", "accepted", *map(str, extra)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read()
    if os.waitstatus_to_exitcode(status):
        raise SystemExit(f"export {' '.join(map(str, extra))} failed:\n{err[-3000:]}")
    return wall, usage.ru_maxrss / 1024.0


def to_mp4(mcap: Path, out: Path) -> int:
    """The recording's frames as H.264 (libx264 defaults), its camera and odometry as the
    sidecar JSON the video reader takes."""
    import av
    import numpy as np

    from ventura_viz.io import open_recording

    rec = open_recording(mcap)
    with av.open(str(out), "w") as c:
        s = c.add_stream("libx264", rate=round(rec.fps or 10))
        (s.width, s.height), s.pix_fmt = rec.image_size, "yuv420p"
        for i, img in rec.iter_frames():
            for p in s.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(img), "rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    t0 = int(rec.timestamps_ns[0])
    side = {"intrinsics": rec.intrinsics.to_dict()}
    if rec.pose_track is not None:
        pt = rec.pose_track
        side["poses"] = {"t_s": ((pt.times_ns - t0) / 1e9).tolist(),
                         "position": pt.positions.tolist(),
                         "orientation_xyzw": pt.quaternions.tolist()}
    out.with_name(out.name + ".json").write_text(json.dumps(side))
    return len(rec)


def reader_seconds(ws: Path, stride: int = 3) -> tuple[float, float]:
    """Decoding every `stride`-th frame of each video (what `export --stride 3` reads): with
    the video reader's keyframe index (a read ahead with no keyframe between decodes on) and
    without it (every read that is not the very next frame seeks and decodes from the
    keyframe before it: the reader before 2026-12-18), same files, same run."""
    from ventura_viz.io import open_recording
    from ventura_viz.io.video_reader import VideoSource
    from ventura_viz.store import Workspace

    w = Workspace(ws)
    paths = [w.store.resolve_path(r.id) for r in w.store.recordings()]
    w.store.close()
    out = []
    for with_index in (True, False):
        t0 = time.perf_counter()
        for path in paths:
            rec = open_recording(path)
            src = rec.images if with_index else VideoSource(rec.source, rec.images._pts)
            for f in range(0, len(rec), stride):
                src.encoded(f)
        out.append(time.perf_counter() - t0)
    return out[0], out[1]


def same_files(a: Path, b: Path) -> bool:
    def files(root: Path) -> dict[str, bytes]:
        return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
                if p.is_file() and p.name != "dataset.json"}
    return files(a) == files(b)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--seed", type=int, default=4242)
    ap.add_argument("--jobs", type=int, default=2, help="worker processes and Ray workers")
    ap.add_argument("--workdir", type=Path,
                    help="keep the videos and their labelled workspace here, and reuse them "
                         "when they are there (default: a temporary folder)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        tmp = Path(scratch)
        data = args.workdir or tmp
        ws = data / "ws"
        if not (ws / "labels.sqlite").exists():
            cli("sample", "--out", data / "mcap", "--episodes", args.episodes, "--seed",
                args.seed, "--width", args.width, "--height", args.height, "--overwrite")
            (data / "video").mkdir(exist_ok=True)
            for m in sorted((data / "mcap").glob("*.mcap")):
                to_mp4(m, data / "video" / (m.stem + ".mp4"))
            cli("autolabel", data / "video", "-w", ws)
            from ventura_viz.store import Workspace

            w = Workspace(ws)
            for r in w.store.recordings():
                w.store.set_review(r.id, 0, r.frames - 1, "accepted")
            w.store.close()
        from ventura_viz.store import Workspace

        w = Workspace(ws)
        source_frames = sum(r.frames for r in w.store.recordings())
        w.store.close()
        serial_s, serial_mb = timed_export(ws, tmp / "serial")
        jobs_s, jobs_mb = timed_export(ws, tmp / "jobs", "--jobs", args.jobs)
        ray_s, ray_mb = timed_export(ws, tmp / "ray", "--ray", "--jobs", args.jobs)
        frames = json.loads((tmp / "serial" / "dataset.json").read_text())["samples"]
        indexed_s, seeking_s = reader_seconds(ws)
        result = {
            "serial_s": round(serial_s, 2), "jobs_s": round(jobs_s, 2),
            "ray_s": round(ray_s, 2),
            "ratio_jobs_to_serial": round(jobs_s / serial_s, 3),
            "ratio_ray_to_serial": round(ray_s / serial_s, 3),
            "outputs_identical": same_files(tmp / "serial", tmp / "jobs")
            and same_files(tmp / "serial", tmp / "ray"),
            "frames": frames, "source_frames": source_frames,
            "read_stride3_s": round(indexed_s, 2),
            "read_stride3_s_seek_per_gap": round(seeking_s, 2),
            "ratio_read_stride3_to_seek_per_gap": round(indexed_s / seeking_s, 3),
            "peak_rss_mb_serial": round(serial_mb, 1), "peak_rss_mb_jobs": round(jobs_mb, 1),
            "peak_rss_mb_ray": round(ray_mb, 1),
        }
    emit(result, args, format="ventura (default)", source="H.264 mp4, libx264 defaults",
         labeller="autolabel defaults", piece_frames=200)


if __name__ == "__main__":
    main()

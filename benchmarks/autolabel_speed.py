"""Auto-label speed with default settings (the `ground` tracker, self-calibration included):
end-to-end frames/s at 320x240 and 640x480 (open, resolve the geometry, track, fit masks,
waypoints, write the store), and peak memory on a long recording. `fps_320x240_lk` is the `lk`
tracker on the same episode in the same run (the baseline; `ratio_to_lk` compares them).

The long recording is made by looping a sample-world episode's frames and odometry to
`--long-frames` (default 10 000) frames. Keys: fps_320x240 (target >= 50 on 2 cores),
fps_640x480, long_frames, peak_rss_mb_short, peak_rss_mb_mid (a third of the long length),
peak_rss_mb_long (bounded: mid and long must match; short recordings never fill a whole tracking
window, so they peak lower).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import emit, peak_rss_mb  # noqa: E402


def make_long(src: Path, out: Path, frames: int) -> None:
    from ventura_viz.io import open_recording
    from ventura_viz.io.mcap_writer import CAMERA_INFO_TOPIC, IMAGE_TOPIC, ODOM_TOPIC, \
        Ros2McapWriter

    rec = open_recording(src)
    poses = rec.poses
    n = len(rec)
    offset = np.zeros(3)
    dt = 100_000_000
    with Ros2McapWriter(out) as w:
        for i in range(frames):
            k = i % n
            if k == 0 and i:
                offset = offset + poses[-1, :3, 3] - poses[0, :3, 3]
            t = i * dt
            w.compressed_image(IMAGE_TOPIC, t, bytes(rec.encoded(k).data))
            w.camera_info(CAMERA_INFO_TOPIC, t, rec.intrinsics)
            q = [0.0, 0.0, 0.0, 1.0]
            from scipy.spatial.transform import Rotation

            q = Rotation.from_matrix(poses[k, :3, :3]).as_quat()
            w.odometry(ODOM_TOPIC, t, poses[k, :3, 3] + offset, q)


def label_once(path: str, tracker: str | None) -> None:
    """Child process: label `path` and print fps and peak RSS (so each run is measured alone)."""
    from ventura_viz.jobs.autolabel import AutolabelConfig, autolabel_recording
    from ventura_viz.store import Workspace

    cfg = AutolabelConfig() if tracker is None else AutolabelConfig(tracker=tracker)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        res = autolabel_recording(Workspace(Path(tmp) / "ws"), path, cfg)
    dt = time.perf_counter() - t0
    rss = peak_rss_mb()
    print(f"{res.frames / dt} {rss}")


def track_speed(path: Path, repo: Path, frames: int, queries: int) -> dict:
    """Tracker speed alone, `lk` against CoTracker3 (the official architecture with RANDOM
    weights: the vendored code has none, so this is speed and memory only, never quality), on
    the first `frames` frames of `path` with `queries` crumbs from its first frame. CPU seconds
    per frame, so the figure does not depend on how many cores were free."""
    from ventura_viz.io import open_recording
    from ventura_viz.tracking import make_tracker

    rec = open_recording(path)
    video = np.stack([rec.frame(i) for i in range(frames)])
    w, h = rec.image_size
    rng = np.random.default_rng(0)
    q = np.c_[np.zeros(queries), rng.uniform([0.2 * w, 0.5 * h], [0.8 * w, 0.95 * h],
                                             (queries, 2))].astype(np.float32)
    out = {}
    for name, tracker in (("lk", make_tracker("lk")),
                          ("cotracker3_random", make_tracker("cotracker3", repo=repo,
                                                             random_weights=True))):
        if name != "lk":
            tracker._load()          # loading is not tracking
        c0, t0 = time.process_time(), time.perf_counter()
        tracker.track(video, q)
        out[f"cpu_s_per_frame_{name}"] = round((time.process_time() - c0) / frames, 3)
        out[f"wall_s_per_frame_{name}"] = round((time.perf_counter() - t0) / frames, 3)
    out["ratio_cotracker3_to_lk_cpu"] = round(out["cpu_s_per_frame_cotracker3_random"]
                                              / max(out["cpu_s_per_frame_lk"], 1e-9), 1)
    out["cotracker3_clip"] = {"frames": frames, "queries": queries, "size": [w, h],
                              "variant": "cotracker3_offline", "weights": "random"}
    return out


def run_child(path: Path, tracker: str | None = None) -> tuple[float, float]:
    out = subprocess.run([sys.executable, __file__, "--child", str(path)]
                         + (["--tracker", tracker] if tracker else []), capture_output=True,
                         text=True, check=True)
    fps, rss = map(float, out.stdout.split()[-2:])
    return fps, rss


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--long-frames", type=int, default=10_000)
    ap.add_argument("--child")
    ap.add_argument("--tracker", help=argparse.SUPPRESS)
    ap.add_argument("--cotracker-repo", type=Path,
                    default=Path(__file__).resolve().parents[2] / "shared" / "vendor" /
                    "co-tracker", help="local co-tracker clone (skipped when absent)")
    ap.add_argument("--cotracker-frames", type=int, default=24)
    ap.add_argument("--cotracker-queries", type=int, default=100)
    args = ap.parse_args()
    if args.child:
        label_once(args.child, args.tracker)
        return
    from ventura_viz.sim.episode import EpisodeConfig, generate_episode

    result = {}
    with tempfile.TemporaryDirectory() as tmp:
        for w, h in ((320, 240), (640, 480)):
            p = Path(tmp) / f"ep_{w}.mcap"
            generate_episode(EpisodeConfig(seed=5, task_type="obstacle_avoidance", width=w,
                                           height=h), p)
            fps, rss = run_child(p)
            result[f"fps_{w}x{h}"] = round(fps, 1)
            if w == 320:
                result["fps_320x240_lk"] = round(run_child(p, "lk")[0], 1)
                if (args.cotracker_repo / "hubconf.py").exists():
                    result.update(track_speed(p, args.cotracker_repo, args.cotracker_frames,
                                              args.cotracker_queries))
                result["ratio_to_lk"] = round(fps / max(result["fps_320x240_lk"], 1e-9), 3)
                result["peak_rss_mb_short"] = round(rss, 1)
                mid = Path(tmp) / "mid.mcap"
                make_long(p, mid, args.long_frames // 3)
                result["peak_rss_mb_mid"] = round(run_child(mid)[1], 1)
                long = Path(tmp) / "long.mcap"
                make_long(p, long, args.long_frames)
                fps_long, rss_long = run_child(long)
                result["long_frames"] = args.long_frames
                result["fps_long"] = round(fps_long, 1)
                result["peak_rss_mb_long"] = round(rss_long, 1)
    result["target_fps_320x240"] = 50
    from dataclasses import asdict

    from ventura_viz.jobs.autolabel import AutolabelConfig

    emit(result, args, autolabel_defaults=asdict(AutolabelConfig()))


if __name__ == "__main__":
    main()

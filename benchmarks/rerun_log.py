"""Rerun logging: frames/s written and .rrd bytes per frame against the JPEG bytes per frame of
the same recording (the baseline: a recording's own camera stream).

A sample-world episode is auto-labelled, then logged with everything (image, pinhole, pose,
trajectory, crumbs with trails, auto and ground-truth masks, waypoints, captions, quality).
Keys: fps_logged, rrd_bytes_per_frame, jpeg_bytes_per_frame, bytes_ratio (target <= 1.2; what
`ventura-viz log` writes by default: the JPEGs as they are, masks as outlines, a thinned set of
crumbs without trails), bytes_ratio_images_only (the recording without labels),
bytes_ratio_full_detail (`--all-crumbs --filled-masks --crumb-trails 3`: every crumb with
trails, masks as class images, as the logger wrote before), peak_rss_mb.

Memory flat in length: the episode looped to `--long-frames` frames (and a third of that), each
auto-labelled, then logged with the defaults in a process of its own: peak_rss_mb_log_short,
peak_rss_mb_log_mid, peak_rss_mb_log_long (the logging process alone; flat when mid and long
match), rrd_bytes_per_frame_long. `--long-frames 0` leaves it out.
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
from _common import emit, peak_rss_mb  # noqa: E402


def log_once(ws: str, path: str, out: str) -> None:
    """Child process: log `path` with its labels from `ws` (the defaults), print peak RSS."""
    from ventura_viz.io import open_recording
    from ventura_viz.rerun_log import log_recording
    from ventura_viz.store import Workspace

    w = Workspace(ws)
    row = w.store.find_recording(Path(path))
    log_recording(open_recording(path), Path(out), store=w.store, recording_id=row.id)
    print(json.dumps({"peak_rss_mb": peak_rss_mb()}))


def log_bare_rerun(path: str, out: str) -> None:
    """Child process, the baseline: the recording's JPEGs and poses through a bare rerun
    RecordingStream (defaults, file sink), print peak RSS."""
    import numpy as np
    import rerun as rr

    from ventura_viz.io import open_recording

    rec = open_recording(path)
    stream = rr.RecordingStream("baseline")
    stream.set_sinks(rr.FileSink(out))
    for i in range(len(rec)):
        stream.set_time("frame", sequence=i)
        stream.set_time("log_time", timestamp=np.datetime64(int(rec.timestamps_ns[i]), "ns"))
        stream.log("camera/image", rr.EncodedImage(contents=bytes(rec.encoded(i).data),
                                                   media_type="image/jpeg"))
        P = rec.poses[i]
        stream.log("world/robot", rr.Transform3D(translation=P[:3, 3], mat3x3=P[:3, :3]))
    stream.flush()
    stream.disconnect()
    print(json.dumps({"peak_rss_mb": peak_rss_mb()}))


def log_in_child(ws: Path | None, path: Path, out: Path) -> float:
    cmd = ["--child-log", str(ws), str(path), str(out)] if ws is not None else \
        ["--child-bare", str(path), str(out)]
    proc = subprocess.run([sys.executable, __file__, *cmd],
                          capture_output=True, text=True, check=False)
    if proc.returncode:
        raise SystemExit(f"logging {path} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])["peak_rss_mb"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--seed", type=int, default=8,
                    help="episode seed (8: the development episode the layers were designed "
                         "on; any other: a report figure)")
    ap.add_argument("--task", default="obstacle_avoidance")
    ap.add_argument("--long-frames", type=int, default=1200,
                    help="length of the looped recording for the memory check (0: skip it)")
    ap.add_argument("--child-log", nargs=3, help=argparse.SUPPRESS)
    ap.add_argument("--child-bare", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child_log:
        log_once(*args.child_log)
        return
    if args.child_bare:
        log_bare_rerun(*args.child_bare)
        return
    from ventura_viz.io import open_recording
    from ventura_viz.jobs.autolabel import AutolabelConfig, autolabel_recording
    from ventura_viz.rerun_log import log_recording
    from ventura_viz.sim.episode import EpisodeConfig, generate_episode
    from ventura_viz.store import Workspace

    with tempfile.TemporaryDirectory() as tmp:
        ep = Path(tmp) / "ep.mcap"
        generate_episode(EpisodeConfig(seed=args.seed, task_type=args.task), ep)
        ws = Workspace(Path(tmp) / "ws")
        autolabel_recording(ws, ep, AutolabelConfig())
        row = ws.store.recordings()[0]
        rec = open_recording(ep)
        jpeg = sum(len(rec.encoded(i).data) for i in range(len(rec))) / len(rec)
        out = Path(tmp) / "all.rrd"
        t0 = time.perf_counter()
        log_recording(rec, out, store=ws.store, recording_id=row.id)
        dt = time.perf_counter() - t0
        plain = Path(tmp) / "plain.rrd"
        log_recording(open_recording(ep), plain)
        full = Path(tmp) / "full.rrd"
        log_recording(rec, full, store=ws.store, recording_id=row.id, all_crumbs=True,
                      filled_masks=True, crumb_trails=3)
        per_frame = out.stat().st_size / len(rec)
        memory = {}
        if args.long_frames:
            from autolabel_speed import make_long

            memory["peak_rss_mb_log_short"] = round(log_in_child(ws.root, ep, Path(tmp) / "s.rrd"), 1)
            for key, n in (("mid", args.long_frames // 3), ("long", args.long_frames)):
                path = Path(tmp) / f"{key}.mcap"
                make_long(ep, path, n)
                autolabel_recording(ws, path, AutolabelConfig())
                rrd = Path(tmp) / f"{key}.rrd"
                memory[f"peak_rss_mb_log_{key}"] = round(log_in_child(ws.root, path, rrd), 1)
                memory[f"peak_rss_mb_rerun_alone_{key}"] = round(
                    log_in_child(None, path, Path(tmp) / f"{key}_bare.rrd"), 1)
                memory[f"frames_{key}"] = n
            memory["rrd_bytes_per_frame_long"] = round(rrd.stat().st_size / args.long_frames)
            span = (args.long_frames - args.long_frames // 3) / 1000
            for who in ("log", "rerun_alone"):
                memory[f"growth_mb_per_1000_frames_{who}"] = round(
                    (memory[f"peak_rss_mb_{who}_long"] - memory[f"peak_rss_mb_{who}_mid"])
                    / span, 2)
            memory["rss_ratio_log_to_rerun_alone_long"] = round(
                memory["peak_rss_mb_log_long"] / memory["peak_rss_mb_rerun_alone_long"], 3)
        emit({**memory, "frames": len(rec), "fps_logged": round(len(rec) / dt, 1),
              "rrd_bytes_per_frame": round(per_frame), "jpeg_bytes_per_frame": round(jpeg),
              "bytes_ratio": round(per_frame / jpeg, 3),
              "bytes_ratio_images_only": round(plain.stat().st_size / len(rec) / jpeg, 3),
              "bytes_ratio_full_detail": round(full.stat().st_size / len(rec) / jpeg, 3),
              "peak_rss_mb": round(peak_rss_mb(), 1),
              "target_bytes_ratio": 1.2}, args, episode="sample world, 320x240",
         labels="autolabel defaults", log="ventura-viz log defaults")


if __name__ == "__main__":
    main()

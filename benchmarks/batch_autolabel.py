"""Batch auto-labelling: N sample-world recordings labelled serially (`autolabel`) and on a
local 2-worker Ray cluster (`autolabel --ray local --jobs 2`) in the same run, with default
labelling settings. Keys: serial_s, ray_s (wall time, the local cluster's start-up and
shut-down included: what a user waits for), ray_startup_s, ray_shutdown_s, ratio_ray_to_serial
(target <= 0.65 on 2 cores), ratio_ray_to_serial_without_cluster_start_stop (what a run on a
cluster that is already up would pay), outputs_identical (the label digest of both workspaces: crumbs, masks,
waypoints, captions), peak_rss_mb_driver (the Ray driver process alone), frames; and, as
the same machine's reference for what two cores give, the same recordings with
`autolabel --jobs 2` (two worker processes, no Ray): ratio_jobs_to_serial.

The recordings are the bundled `sample_data/` episodes (`--recordings` to choose others); each
run is a separate process so its memory is measured alone.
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

ROOT = Path(__file__).resolve().parents[1]


def run_once(mode: str, ws: str, paths: list[str], jobs: int) -> None:
    """Child process: label `paths` into `ws` and print wall time, peak RSS and the digest."""

    from ventura_viz.jobs.autolabel import AutolabelConfig, label_many
    from ventura_viz.store import Workspace
    from ventura_viz.store.digest import label_digest

    cfg = AutolabelConfig()
    t0 = time.perf_counter()
    startup = shutdown = 0.0
    if mode == "ray":
        import ray

        from ventura_viz.jobs.distributed import label_many_ray

        ray.init(num_cpus=jobs, include_dashboard=False, configure_logging=False,
                 logging_level="warning", object_store_memory=256 * 1024 * 1024)
        startup = time.perf_counter() - t0
        results = label_many_ray(ws, [Path(p) for p in paths], cfg)
        t_stop = time.perf_counter()
        ray.shutdown()
        shutdown = time.perf_counter() - t_stop
    else:
        results = label_many(ws, [Path(p) for p in paths], cfg,
                             jobs=jobs if mode == "jobs" else 1)
    wall = time.perf_counter() - t0
    bad = [r for r in results if r["status"] != "labelled"]
    if bad:
        raise SystemExit(f"{mode}: {bad}")
    w = Workspace(ws)
    print(json.dumps({"wall_s": wall, "startup_s": startup, "shutdown_s": shutdown,
                      "frames": sum(r["frames"] for r in results),
                      "peak_rss_mb": peak_rss_mb(),
                      "digest": label_digest(w.store)}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recordings", type=Path, default=ROOT / "sample_data")
    ap.add_argument("--count", type=int, default=10, help="how many recordings (sorted)")
    ap.add_argument("--jobs", type=int, default=2, help="Ray workers (and --jobs processes)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args, rest = ap.parse_known_args()
    if args.child:
        run_once(args.child[0], args.child[1], rest, args.jobs)
        return
    paths = [str(p) for p in sorted(args.recordings.glob("*.mcap"))[:args.count]]
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for mode in ("serial", "ray", "jobs"):
            proc = subprocess.run([sys.executable, __file__, "--child", mode,
                                   f"{tmp}/{mode}", "--jobs", str(args.jobs), *paths],
                                  capture_output=True, text=True, check=False)
            if proc.returncode:
                raise SystemExit(f"{mode} run failed:\n{proc.stderr[-3000:]}")
            out[mode] = json.loads(proc.stdout.strip().splitlines()[-1])
    result = {
        "serial_s": round(out["serial"]["wall_s"], 2),
        "ray_s": round(out["ray"]["wall_s"], 2),
        "ray_startup_s": round(out["ray"]["startup_s"], 2),
        "ratio_ray_to_serial": round(out["ray"]["wall_s"] / out["serial"]["wall_s"], 3),
        "ray_shutdown_s": round(out["ray"]["shutdown_s"], 2),
        # the labelling alone, without starting and stopping the local cluster (paid once
        # per cluster, not per run, where one is already up: `--ray ADDRESS`)
        "ratio_ray_to_serial_without_cluster_start_stop": round(
            (out["ray"]["wall_s"] - out["ray"]["startup_s"] - out["ray"]["shutdown_s"])
            / out["serial"]["wall_s"], 3),
        "outputs_identical": out["serial"]["digest"] == out["ray"]["digest"],
        "jobs_s": round(out["jobs"]["wall_s"], 2),
        "ratio_jobs_to_serial": round(out["jobs"]["wall_s"] / out["serial"]["wall_s"], 3),
        "peak_rss_mb_driver": round(out["ray"]["peak_rss_mb"], 1),
        "peak_rss_mb_serial": round(out["serial"]["peak_rss_mb"], 1),
        "frames": out["serial"]["frames"],
        "recordings": len(paths),
    }
    emit(result, args, tracker="ground (default)", piece_frames="3000 (default)",
         recordings_dir=str(args.recordings))


if __name__ == "__main__":
    main()

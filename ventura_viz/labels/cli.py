"""`ventura-viz autolabel`: label one or many recordings into a workspace."""

from __future__ import annotations

import argparse
import os
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict
from pathlib import Path

from ventura_viz.cli import add_workspace_arg, command
from ventura_viz.errors import VenturaError
from ventura_viz.procs import die_with_parent


def _config(args: argparse.Namespace):
    from ventura_viz.labels.autolabel import AutolabelConfig

    options = {}
    if args.tracker == "cotracker3":
        options = {"repo": args.cotracker_repo, "checkpoint": args.cotracker_checkpoint}
    return AutolabelConfig(tracker=args.tracker, crumb_interval_s=args.crumb_interval,
                           horizon_s=args.horizon, robot_width_m=args.robot_width,
                           tracker_options=options)


def _endpoint(args: argparse.Namespace):
    from ventura_viz.labels.captions import ChatEndpoint

    base = args.caption_endpoint or os.environ.get("VENTURA_CAPTION_BASE_URL")
    if not base:
        return None
    key = os.environ.get(args.caption_key_env, "")
    return ChatEndpoint(base_url=base, api_key=key, model=args.caption_model)


def _label_one(job: tuple) -> dict:
    """Worker: one recording (own process, own store connection)."""
    from ventura_viz.labels.autolabel import autolabel_recording
    from ventura_viz.store.workspace import Workspace

    ws_root, path, cfg, force, endpoint, position = job
    from tqdm import tqdm

    ws = Workspace(ws_root, author="autolabel")
    bar = tqdm(total=None, desc=Path(path).name[:32], unit="frame", position=position,
               leave=False)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    try:
        return asdict(autolabel_recording(ws, path, cfg, force=force, endpoint=endpoint,
                                          progress=progress))
    except VenturaError as exc:
        from ventura_viz.store.label_store import StoreError

        # The store itself failing (full disk, damage) fails every recording alike: stop.
        return {"recording": Path(path).name, "status": "error", "error": str(exc),
                "fatal": isinstance(exc, StoreError), "warnings": []}
    except OSError as exc:  # a full disk while writing, a file that vanished
        from ventura_viz.errors import describe_os_error

        return {"recording": Path(path).name, "status": "error",
                "error": describe_os_error(exc), "fatal": True, "warnings": []}
    finally:
        bar.close()


@command("autolabel", "auto-label recordings: breadcrumb tracks, path masks, waypoints, captions")
def _autolabel_args(p: argparse.ArgumentParser):
    p.add_argument("paths", nargs="+", type=Path, metavar="PATH",
                   help="recordings or folders of recordings")
    add_workspace_arg(p)
    p.add_argument("--tracker", choices=["lk", "cotracker3", "geometric"], default="lk",
                   help="lk: OpenCV Lucas-Kanade, offline (default); cotracker3: Meta's "
                        "CoTracker3 (licence CC-BY-NC-4.0, weights via torch.hub or "
                        "--cotracker-repo); geometric: odometry + camera model baseline")
    p.add_argument("--crumb-interval", type=float, default=0.25,
                   help="seconds between crumb drops (default 0.25, the paper's value)")
    p.add_argument("--horizon", type=float, default=12.0,
                   help="seconds each crumb is tracked back (default 12)")
    p.add_argument("--robot-width", type=float, default=0.5,
                   help="robot width in metres, sizes the seed box (default 0.5)")
    p.add_argument("--cotracker-repo", type=Path, help="local clone of facebookresearch/co-tracker")
    p.add_argument("--cotracker-checkpoint", type=Path, help="CoTracker3 checkpoint (.pth)")
    p.add_argument("--caption-endpoint", help="OpenAI-compatible base URL for caption variants "
                                              "(or $VENTURA_CAPTION_BASE_URL)")
    p.add_argument("--caption-key-env", default="VENTURA_CAPTION_API_KEY",
                   help="environment variable holding the endpoint's API key")
    p.add_argument("--caption-model", default="gpt-4o-mini", help="model name for the endpoint")
    p.add_argument("--jobs", type=int, default=1, help="recordings labelled in parallel")
    p.add_argument("--force", action="store_true", help="re-label finished recordings")

    def run(args: argparse.Namespace) -> int:
        from tqdm import tqdm

        from ventura_viz.io import expand_paths
        from ventura_viz.store.workspace import Workspace

        if args.crumb_interval <= 0 or args.horizon <= 0:
            raise VenturaError("--crumb-interval and --horizon must be positive")
        Workspace(args.workspace)  # create / validate before forking workers
        paths = expand_paths(args.paths)
        if not paths:
            raise VenturaError("no recordings found in the given paths")
        cfg, endpoint = _config(args), _endpoint(args)
        jobs = [(args.workspace, str(p), cfg, args.force, endpoint, 1 + (i % max(args.jobs, 1)))
                for i, p in enumerate(paths)]
        results = []
        overall = tqdm(total=len(jobs), desc="recordings", unit="rec", position=0)
        try:
            if args.jobs <= 1:
                for j in jobs:
                    results.append(_label_one(j))
                    overall.update(1)
                    if results[-1].get("fatal"):
                        break
            else:
                with ProcessPoolExecutor(max_workers=args.jobs,
                                         initializer=die_with_parent) as pool:
                    futures = [pool.submit(_label_one, j) for j in jobs]
                    for fut in as_completed(futures):
                        results.append(fut.result())
                        overall.update(1)
                        if results[-1].get("fatal"):
                            for other in futures:
                                other.cancel()
                            break
        finally:
            overall.close()
        done = {r["recording"] for r in results}
        results += [{"recording": Path(j[1]).name, "status": "not run", "warnings": []}
                    for j in jobs if Path(j[1]).name not in done]
        print_summary(results)
        errors = list(dict.fromkeys(r["error"] for r in results if r["status"] == "error"))
        for e in errors:
            print(f"ventura-viz: error: {e}", file=sys.stderr)
        return 2 if errors else 0

    return run


def print_summary(results: list[dict]) -> None:
    print(f"\n{'recording':<40} {'status':<9} {'frames':>6} {'ok':>5} {'failed':>6} "
          f"{'inside':>6} {'IoU-GT':>6}")
    for r in sorted(results, key=lambda r: r["recording"]):
        iou = r.get("median_iou_vs_ground_truth")
        print(f"{r['recording'][:40]:<40} {r['status']:<9} {r.get('frames', 0):>6} "
              f"{r.get('labelled', 0):>5} {r.get('failed', 0):>6} "
              f"{r.get('mean_inside_fraction', 0):>6.2f} "
              f"{(f'{iou:.2f}' if iou is not None else '-'):>6}")
        if r.get("error"):
            print(f"    error: {r['error']}")
        for w in r.get("warnings", []):
            print(f"    note: {w}")

"""`ventura-viz autolabel`: label one or many recordings into a workspace."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ventura_viz.commands._args import (
    GEOMETRY_FLAGS,
    add_geometry_args,
    add_topic_args,
    add_workspace_arg,
    geometry_kwargs,
    positive_float,
    positive_int,
    topic_kwargs,
)
from ventura_viz.errors import VenturaError
from ventura_viz.vocab import TRACKERS

NAME = "autolabel"
AFTER_THE_RECORDINGS = "; put --ray after the recordings (`autolabel PATH... --ray`)"
HELP = "auto-label recordings: breadcrumb tracks, path masks, waypoints, captions"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ventura_viz.jobs.autolabel import AutolabelConfig

    d = AutolabelConfig()
    # "*" and a check in run(): `--ray PATH` swallows the only recording, and argparse's own
    # "required: PATH" would not say why
    p.add_argument("paths", nargs="*", type=Path, metavar="PATH",
                   help="recordings or folders of recordings")
    add_workspace_arg(p)
    add_topic_args(p, stored=True)
    p.add_argument("--tracker", choices=TRACKERS, default=d.tracker,
                   help=f"ground: crumbs carried by the ground plane's homography, refined by "
                        f"local Lucas-Kanade (offline; default {d.tracker}); lk: OpenCV "
                        "Lucas-Kanade alone; cotracker3: Meta's CoTracker3 (licence "
                        "CC-BY-NC-4.0, weights via torch.hub or --cotracker-repo); geometric: "
                        "odometry + camera model baseline")
    p.add_argument("--crumb-interval", type=positive_float, default=d.crumb_interval_s,
                   help=f"seconds between crumb drops (default {d.crumb_interval_s:g}, the "
                        "paper's value)")
    p.add_argument("--horizon", type=positive_float, default=d.horizon_s,
                   help=f"seconds each crumb is tracked back (default {d.horizon_s:g})")
    p.add_argument("--cotracker-repo", type=Path, help="local clone of facebookresearch/co-tracker")
    p.add_argument("--cotracker-checkpoint", type=Path, help="CoTracker3 checkpoint (.pth)")
    p.add_argument("--caption-endpoint", help="OpenAI-compatible base URL for caption variants "
                                              "(or $VENTURA_CAPTION_BASE_URL)")
    p.add_argument("--caption-key-env", default="VENTURA_CAPTION_API_KEY",
                   help="environment variable holding the endpoint's API key")
    p.add_argument("--caption-model", default="gpt-4o-mini", help="model name for the endpoint")
    p.add_argument("--jobs", type=positive_int, default=None,
                   help="recordings labelled in parallel on this machine (default 1; with "
                        "--ray local: the local cluster's workers, default one per core)")
    p.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                   help="label on a Ray cluster: 'local' (the default when no ADDRESS is "
                        "given: a cluster started on this machine), 'auto' (the cluster this "
                        "machine joined with `ray start`), HOST:PORT or ray://HOST:PORT (Ray "
                        "Client). One task per recording, "
                        "long ones in pieces; only this process writes the workspace. Put it "
                        "after the recordings")
    p.add_argument("--piece-frames", type=positive_int, default=None,
                   help="with --ray: recordings longer than this are split into pieces of "
                        "about this many frames, labelled as separate tasks (default 3000)")
    p.add_argument("--force", action="store_true", help="re-label finished recordings")
    add_geometry_args(p)
    p.add_argument("--reset-geometry", action="store_true",
                   help="forget what the workspace remembers of the robot geometry (edits made "
                        "in the app, the last self-calibration) and resolve it afresh")


def run(args: argparse.Namespace) -> int:
    from ventura_viz.io import expand_paths
    from ventura_viz.jobs.autolabel import AutolabelConfig, label_many
    from ventura_viz.labels.captions import ChatEndpoint

    if args.crumb_interval < 0.02:
        raise VenturaError(f"--crumb-interval {args.crumb_interval:g} s is too short (at least "
                           "0.02 s; the paper drops crumbs every 0.25 s)")
    if args.horizon > 3600:
        raise VenturaError(f"--horizon {args.horizon:g} s is too long (at most 3600 s)")
    geo = geometry_kwargs(args)   # one clear error, before any work
    if args.piece_frames is not None and args.ray is None:
        raise VenturaError("--piece-frames needs --ray")
    if not args.paths:
        if args.ray is not None and args.ray not in ("local", "auto"):
            raise VenturaError(f"no recordings given: --ray took {args.ray!r} as the cluster's "
                               "address; put --ray after the recordings "
                               "(`autolabel PATH... --ray`)")
        raise VenturaError("give the recordings to label (autolabel PATH... -w WS)")
    if args.ray is not None:
        from ventura_viz.cluster import check_address

        check_address(args.ray, AFTER_THE_RECORDINGS)
    paths = expand_paths(args.paths)
    if not paths:
        raise VenturaError("no recordings found in the given paths")
    options = {}
    if args.tracker == "cotracker3":
        options = {"repo": args.cotracker_repo, "checkpoint": args.cotracker_checkpoint}
    cfg = AutolabelConfig(tracker=args.tracker, crumb_interval_s=args.crumb_interval,
                          horizon_s=args.horizon, tracker_options=options,
                          reset_geometry=args.reset_geometry, **geo)
    base = args.caption_endpoint or os.environ.get("VENTURA_CAPTION_BASE_URL")
    endpoint = (ChatEndpoint(base_url=base, api_key=os.environ.get(args.caption_key_env, ""),
                             model=args.caption_model) if base else None)
    if args.ray is not None:
        from ventura_viz.jobs.distributed import DEFAULT_PIECE_FRAMES, label_many_ray

        address = check_address(args.ray)
        jobs = args.jobs or os.cpu_count() or 1
        results = label_many_ray(args.workspace, paths, cfg, address=address,
                                 num_cpus=jobs if address == "local" else None,
                                 topics=topic_kwargs(args) or None, force=args.force,
                                 endpoint=endpoint,
                                 piece_frames=args.piece_frames or DEFAULT_PIECE_FRAMES,
                                 progress=True)
    else:
        results = label_many(args.workspace, paths, cfg, topics=topic_kwargs(args) or None,
                             force=args.force, endpoint=endpoint, jobs=args.jobs or 1,
                             progress=True)
    print_summary(results)
    ignored = _flags_without_effect(args, geo)
    skipped = [r for r in results if r["status"] == "skipped"]
    if skipped and ignored:
        # Review: the flags were taken without a word on recordings already labelled.
        print(f"note: {len(skipped)} recording(s) were labelled already and skipped; "
              f"{', '.join(ignored)} changed nothing for them: give --force to label them "
              "again with it", file=sys.stderr)
    errors = list(dict.fromkeys(r["error"] for r in results if r["status"] == "error"))
    for e in errors:
        print(f"ventura-viz: error: {e}", file=sys.stderr)
    return 2 if errors else 0


def _flags_without_effect(args: argparse.Namespace, geo: dict) -> list[str]:
    """The labelling flags given (set apart from their defaults) that only act on a labelling
    run: a skipped recording is not run."""
    flags = [flag for flag, name, _ in GEOMETRY_FLAGS if name in geo["geometry"]]
    for flag, given in (("--robot", bool(args.robot)),
                        ("--no-self-calibration", args.no_self_calibration),
                        ("--reset-geometry", args.reset_geometry)):
        if given:
            flags.append(flag)
    return flags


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

"""`ventura-viz export`: a curated dataset from a workspace."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from ventura_viz.commands._args import (
    add_workspace_arg,
    nonnegative_float,
    positive_int,
)
from ventura_viz.vocab import PROVENANCES, REVIEW_STATUSES, TASK_TYPES

NAME = "export"
HELP = "export a curated dataset (ventura Parquet, GNM, MCAP with labels, or LeRobot v3)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ventura_viz.datasets.export import ExportOptions
    from ventura_viz.datasets.schema import FORMATS

    d = ExportOptions()
    add_workspace_arg(p)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--format", choices=FORMATS, default=d.format,
                   help=f"ventura: images/, masks/, samples.parquet, dataset.json (default "
                        f"{d.format}); gnm: GNM/NoMaD/LeLaN trajectory folders; mcap: "
                        "recordings with label channels; lerobot: a LeRobot v3.0 dataset (an "
                        "episode per recording, the camera as H.264 video, the path mask as an "
                        "image feature, waypoints as the action, the instruction as the task)")
    p.add_argument("--status", nargs="+", choices=REVIEW_STATUSES, default=list(d.statuses),
                   help=f"review statuses to include (default: {' '.join(d.statuses)})")
    p.add_argument("--task-types", nargs="+", choices=TASK_TYPES, help="only these task types")
    p.add_argument("--recordings", nargs="+", help="only these recordings (names or ids)")
    p.add_argument("--split", nargs=3, type=nonnegative_float, default=list(d.fractions),
                   metavar=("TRAIN", "VAL", "TEST"),
                   help="split fractions by recording (default "
                        f"{' '.join(f'{x:g}' for x in d.fractions)})")
    p.add_argument("--seed", type=int, default=d.seed, help="split seed")
    p.add_argument("--mask-source", choices=("label",) + PROVENANCES, default=d.mask_source,
                   help="label = the frame's label: edited, else propagated, else auto "
                        "(default); or one provenance")
    p.add_argument("--stride", type=positive_int, default=d.stride, help="export every n-th frame")
    p.add_argument("--min-mask-area", type=nonnegative_float, default=d.min_mask_area,
                   metavar="FRACTION",
                   help="leave out frames whose mask covers less than this fraction of the "
                        "image, e.g. 0.02 for closed-loop rollouts whose path left the view "
                        f"(default {d.min_mask_area:g}: keep every frame)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing export")
    p.add_argument("--jobs", type=positive_int, default=None,
                   help="ventura and gnm formats: re-encode images (video, raw and PNG "
                        "sources; logged JPEG is copied) in this many worker processes "
                        "(default 1: in this process). With --ray local: the local cluster's "
                        "workers (default one per core); with another --ray ADDRESS the "
                        "cluster's CPUs decide. Same files either way")
    p.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                   help="re-encode images on a Ray cluster: 'local' (the default when no "
                        "ADDRESS is given), 'auto', HOST:PORT or ray://HOST:PORT; the "
                        "recordings must be reachable from every node. Only this process "
                        "writes the export")


def run(args: argparse.Namespace) -> int:
    from ventura_viz.datasets.export import ExportOptions, export_dataset
    from ventura_viz.store.workspace import Workspace

    ray_address = None
    if args.ray is not None:
        from ventura_viz.cluster import check_address

        ray_address = check_address(args.ray)
    ws = Workspace(args.workspace, create=False)
    opts = ExportOptions(format=args.format, statuses=tuple(args.status),
                         task_types=tuple(args.task_types) if args.task_types else None,
                         recordings=tuple(args.recordings) if args.recordings else None,
                         fractions=tuple(args.split), seed=args.seed,
                         mask_source=args.mask_source, stride=args.stride,
                         min_mask_area=args.min_mask_area)
    jobs = args.jobs or ((os.cpu_count() or 1) if ray_address == "local" else 1)
    res = export_dataset(ws, args.out, opts, overwrite=args.overwrite, progress=True,
                         jobs=jobs, ray_address=ray_address)
    for note in res.notes:
        print(f"note: {note}")
    print(f"exported {res.samples} samples ({res.format}) to {res.path}")
    for why, n in sorted(res.left_out.items()):
        print(f"  left out {n} frame(s) {why}")
    for split, n in sorted(res.counts["split"].items()):
        print(f"  {split:<6} {n}")
    for task, n in sorted(res.counts["task_type"].items()):
        print(f"  {task:<20} {n}")
    return 0

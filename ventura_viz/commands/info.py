"""`ventura-viz info`: what a recording holds."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ventura_viz.commands._args import (
    add_geometry_args,
    add_topic_args,
    geometry_kwargs,
    topic_kwargs,
)

NAME = "info"
HELP = "summarise a recording (format, topics, frames, fps, intrinsics, poses, robot geometry)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("paths", nargs="+", type=Path, metavar="PATH",
                   help="recordings: .mcap, .bag, ROS 2 bag, video, image folder")
    p.add_argument("--json", action="store_true", help="print one JSON object per recording")
    p.add_argument("--verify", action="store_true",
                   help="decode every frame and report the ones that fail")
    add_topic_args(p)
    add_geometry_args(p)


def run(args: argparse.Namespace) -> int:
    from ventura_viz.io import expand_paths, open_recording
    from ventura_viz.geometry.robot import resolve_geometry
    from ventura_viz.io.summary import format_summary, summarise

    for path in expand_paths(args.paths):
        rec = open_recording(path, **topic_kwargs(args))
        info = summarise(rec, verify=args.verify)
        g = geometry_kwargs(args)
        geometry = resolve_geometry(rec, overrides=g["geometry"], profile=g["robot"],
                                    calibrate=g["self_calibrate"])
        info["geometry"] = geometry.to_dict()
        if args.json:
            print(json.dumps(info), flush=True)
        else:
            lines = [format_summary(info), "  robot geometry"]
            lines += [f"    {line}" for line in geometry.describe()]
            lines += [f"    note: {n}" for n in geometry.notes]
            print("\n".join(lines), flush=True)
    return 0

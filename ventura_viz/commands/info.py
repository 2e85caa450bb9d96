"""`ventura-viz info`: what a recording holds."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ventura_viz.commands._args import add_topic_args, topic_kwargs

NAME = "info"
HELP = "summarise a recording (format, topics, frames, fps, intrinsics, poses)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("paths", nargs="+", type=Path, metavar="PATH",
                   help="recordings: .mcap, .bag, ROS 2 bag, video, image folder")
    p.add_argument("--json", action="store_true", help="print one JSON object per recording")
    p.add_argument("--verify", action="store_true",
                   help="decode every frame and report the ones that fail")
    add_topic_args(p)


def run(args: argparse.Namespace) -> int:
    from ventura_viz.io import expand_paths, open_recording
    from ventura_viz.io.summary import format_summary, summarise

    for path in expand_paths(args.paths):
        rec = open_recording(path, **topic_kwargs(args))
        info = summarise(rec, verify=args.verify)
        print(json.dumps(info) if args.json else format_summary(info), flush=True)
    return 0

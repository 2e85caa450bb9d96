"""`ventura-viz convert`: any supported recording to ROS 2 MCAP."""

from __future__ import annotations

import argparse
from pathlib import Path

from ventura_viz.commands._args import add_topic_args, topic_kwargs
from ventura_viz.errors import VenturaError

NAME = "convert"
HELP = "convert any supported recording to ROS 2 MCAP"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", type=Path, metavar="PATH", help="input recording")
    p.add_argument("out", type=Path, metavar="OUT.mcap", help="output MCAP file")
    p.add_argument("--overwrite", action="store_true", help="replace OUT.mcap if it exists")
    add_topic_args(p)


def run(args: argparse.Namespace) -> int:
    from ventura_viz.io import open_recording
    from ventura_viz.io.mcap_writer import write_recording

    if args.out.suffix != ".mcap":
        raise VenturaError("output must end in .mcap", args.out)
    if args.out.exists() and not args.out.is_dir() and not args.overwrite:
        raise VenturaError("exists; choose another name or pass --overwrite", args.out)
    rec = open_recording(args.path, **topic_kwargs(args))
    out = write_recording(rec, args.out, progress=True)
    print(f"wrote {out} ({len(rec)} frames)")
    return 0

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
    p.add_argument("--jpeg", type=jpeg_quality, nargs="?", const=95, metavar="QUALITY",
                   help="store a video's frames as JPEG at QUALITY (1-100; 95 when left out) "
                        "instead of lossless PNG, many times larger than the video; frames "
                        "that are JPEG or PNG already are copied as they are either way")
    add_topic_args(p)


def jpeg_quality(text: str) -> int:
    try:
        q = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 1 <= q <= 100:
        raise argparse.ArgumentTypeError(f"{q} is not a JPEG quality (1 to 100)")
    return q


def run(args: argparse.Namespace) -> int:
    from ventura_viz.io import open_recording
    from ventura_viz.io.mcap_writer import write_recording

    if args.out.suffix != ".mcap":
        raise VenturaError("output must end in .mcap", args.out)
    if args.out.exists() and not args.out.is_dir() and not args.overwrite:
        raise VenturaError("exists; choose another name or pass --overwrite", args.out)
    rec = open_recording(args.path, **topic_kwargs(args))
    out = write_recording(rec, args.out, progress=True, jpeg_quality=args.jpeg)
    size = out.stat().st_size
    print(f"wrote {out} ({len(rec)} frames, {size / 1e6:.1f} MB)")
    source = rec.source.stat().st_size if rec.source.is_file() else 0
    if args.jpeg is None and rec.format == "video" and source and size > 4 * source:
        print(f"note: {size / source:.0f}x the video's size: its frames are stored as lossless "
              "PNG; --jpeg stores them as JPEG (quality 95)")
    return 0

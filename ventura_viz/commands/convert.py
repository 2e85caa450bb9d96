"""`ventura-viz convert`: any supported recording to ROS 2 MCAP."""

from __future__ import annotations

import argparse
from pathlib import Path

from ventura_viz.commands._args import add_topic_args, topic_kwargs
from ventura_viz.errors import VenturaError, check_no_file_in_the_way

NAME = "convert"
HELP = "convert any supported recording to ROS 2 MCAP"
DEFAULT_JPEG_QUALITY = 95


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", type=Path, metavar="PATH", help="input recording")
    p.add_argument("out", type=Path, metavar="OUT.mcap", help="output MCAP file")
    p.add_argument("--overwrite", action="store_true", help="replace OUT.mcap if it exists")
    p.add_argument("--jpeg", action="store_true",
                   help="store a video's frames as JPEG (see --jpeg-quality) instead of "
                        "lossless PNG, which is many times the video's size; frames that are "
                        "JPEG or PNG already are copied as they are either way")
    p.add_argument("--jpeg-quality", type=jpeg_quality, metavar="Q",
                   help=f"JPEG quality for --jpeg, 1-100 (default {DEFAULT_JPEG_QUALITY})")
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
    check_no_file_in_the_way(args.out)
    rec = open_recording(args.path, **topic_kwargs(args))
    if args.jpeg_quality is not None and not args.jpeg:
        raise VenturaError("--jpeg-quality applies with --jpeg: add --jpeg")
    first_kind = rec.encoded(0).kind if len(rec) else None
    quality = (args.jpeg_quality or DEFAULT_JPEG_QUALITY) if args.jpeg else None
    out = write_recording(rec, args.out, progress=True, jpeg_quality=quality)
    size = out.stat().st_size
    print(f"wrote {out} ({len(rec)} frames, {size / 1e6:.1f} MB)")
    source = rec.source.stat().st_size if rec.source.is_file() else 0
    if args.jpeg and first_kind != "raw":
        print(f"note: --jpeg changed nothing: the frames are {first_kind} images already, "
              "copied as they are")
    elif not args.jpeg and first_kind == "raw" and source and size > 4 * source:
        print(f"note: {size / source:.0f}x the input's size: its frames are stored as lossless "
              f"PNG; --jpeg stores them as JPEG (quality {DEFAULT_JPEG_QUALITY})")
    return 0

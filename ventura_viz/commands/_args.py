"""Arguments shared by several verbs."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from ventura_viz.errors import VenturaError

DEFAULT_WORKSPACE = Path(os.environ.get("VENTURA_WORKSPACE", "ventura_workspace"))


def add_workspace_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workspace", "-w", type=Path, default=DEFAULT_WORKSPACE,
                   help=f"workspace folder (default: {DEFAULT_WORKSPACE}, or $VENTURA_WORKSPACE)")


def add_topic_args(p: argparse.ArgumentParser, *, stored: bool = False) -> None:
    """--image-topic / --pose-topic / --camera-info-topic. With `stored`, a choice is kept with
    the recording in the workspace and used by every later verb and the app."""
    keep = " (remembered by the workspace)" if stored else ""
    p.add_argument("--image-topic", help="camera topic (default: the image topic with most "
                                         f"messages){keep}")
    p.add_argument("--pose-topic", help=f"odometry or pose topic (default: auto-detected){keep}")
    p.add_argument("--camera-info-topic", help="intrinsics topic (default: matches the image "
                                               f"topic){keep}")


def topic_kwargs(args: argparse.Namespace) -> dict:
    """The topics given on the command line (only those given)."""
    got = dict(image_topic=args.image_topic, pose_topic=args.pose_topic,
               camera_info_topic=args.camera_info_topic)
    return {k: v for k, v in got.items() if v is not None}


def parse_range(text: str, frames: int) -> tuple[int, int]:
    """START:END (inclusive; either may be left out) or 'all', checked against `frames`."""
    if text == "all":
        return 0, frames - 1
    try:
        a, b = text.split(":")
        start, end = int(a or 0), int(b) if b else frames - 1
    except ValueError:
        raise VenturaError(f"frame range {text!r} must be START:END or 'all'") from None
    if start > end:
        raise VenturaError(f"frame range {text!r} is reversed: START must not be after END")
    if not 0 <= start <= end < frames:
        raise VenturaError(f"frame range {text!r} is outside 0..{frames - 1}")
    return start, end

"""Arguments shared by several verbs."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from ventura_viz.errors import VenturaError

def _number(kind, text: str, *, positive: bool = False, nonnegative: bool = False):
    try:
        v = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a{'n integer' if kind is int else ' number'}") from None
    import math

    if kind is float and not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number")
    if positive and v <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be greater than 0")
    if nonnegative and v < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must not be negative")
    return v


def finite_float(text: str) -> float:
    """argparse type: a finite float (no nan / inf)."""
    return _number(float, text)


def positive_float(text: str) -> float:
    return _number(float, text, positive=True)


def nonnegative_float(text: str) -> float:
    return _number(float, text, nonnegative=True)


def positive_int(text: str) -> int:
    return _number(int, text, positive=True)


def nonnegative_int(text: str) -> int:
    return _number(int, text, nonnegative=True)


def port_number(text: str) -> int:
    """A TCP port: 0 (any free one) to 65535."""
    port = _number(int, text, nonnegative=True)
    if port > 65535:
        raise argparse.ArgumentTypeError(f"a port is 0 to 65535, not {port}")
    return port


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


def parse_range(text: str, frames: int, recording: str = "") -> tuple[int, int]:
    """START:END (inclusive; either may be left out) or 'all', checked against `frames` (of
    `recording`, named in the error)."""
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
        raise VenturaError(f"frame range {text!r} is outside 0..{frames - 1}"
                           + (f" ({recording} has {frames} frames)" if recording else ""))
    return start, end


GEOMETRY_FLAGS = (("--camera-height", "height_m", "camera height above the ground, m"),
                  ("--camera-pitch", "pitch_deg", "camera pitch, degrees down"),
                  ("--camera-roll", "roll_deg", "camera roll, degrees (right side down)"),
                  ("--camera-forward", "forward_m", "camera ahead of the robot centre, m"),
                  ("--camera-lateral", "lateral_m", "camera left of the robot centre, m"),
                  ("--camera-yaw", "yaw_deg", "camera turned left, degrees"),
                  ("--robot-width", "width_m", "robot width, m"),
                  ("--camera-to-front", "front_m", "camera to the front of the footprint, m"))


def add_geometry_args(p: argparse.ArgumentParser) -> None:
    """--robot PROFILE and the explicit geometry flags (they beat /tf_static, the profile and
    self-calibration, field by field)."""
    from ventura_viz.geometry.robot import shipped_profiles

    g = p.add_argument_group(
        "robot geometry", "where the camera sits and how wide the robot is; each value comes "
        "from the best source that has it: these flags, the log's /tf_static, --robot, the "
        "log's metadata, self-calibration from odometry and the video, then assumptions")
    g.add_argument("--robot", metavar="PROFILE",
                   help="robot profile: a .json/.yaml file or one of "
                        f"{', '.join(shipped_profiles())}")
    for flag, _, text in GEOMETRY_FLAGS:
        g.add_argument(flag, type=finite_float, metavar="X", help=text)
    g.add_argument("--no-self-calibration", action="store_true",
                   help="never estimate the mount from the video, nor reuse an earlier estimate "
                        "(assumptions fill what no other source gives)")


def geometry_kwargs(args: argparse.Namespace) -> dict:
    """{"robot", "geometry", "self_calibrate"} from the geometry flags, each value checked
    (an error names its flag) and the profile read, before any work starts."""
    from ventura_viz.geometry.robot import GeometryError, RobotGeometry, load_profile

    values = {}
    for flag, name, _ in GEOMETRY_FLAGS:
        v = getattr(args, flag.lstrip("-").replace("-", "_"))
        if v is not None:
            try:
                RobotGeometry().with_values({name: v}, "flag")
            except GeometryError as exc:
                raise VenturaError(f"{flag}: {exc}") from None
            values[name] = v
    if args.robot:
        load_profile(args.robot)
    return {"robot": args.robot, "geometry": values,
            "self_calibrate": not args.no_self_calibration}

"""The `ventura-viz` command line: one console script, one verb per job.

Expected mistakes (bad files, wrong flags) print one line `ventura-viz: error: ...` and exit 2;
Ctrl-C exits 130 after the running job has left its outputs consistent.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Callable

from ventura_viz import __version__
from ventura_viz.errors import VenturaError, describe_os_error

DEFAULT_WORKSPACE = Path(os.environ.get("VENTURA_WORKSPACE", "ventura_workspace"))

Command = Callable[[argparse.Namespace], int]
AddArgs = Callable[[argparse.ArgumentParser], Command]
_COMMANDS: dict[str, tuple[AddArgs, str]] = {}


def command(name: str, help: str):
    """Register a verb: the decorated function adds arguments and returns the runner."""

    def wrap(add_args: AddArgs) -> AddArgs:
        _COMMANDS[name] = (add_args, help)
        return add_args

    return wrap


def add_topic_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--image-topic", help="camera topic (default: the image topic with most "
                                         "messages)")
    p.add_argument("--pose-topic", help="odometry or pose topic (default: auto-detected)")
    p.add_argument("--camera-info-topic", help="intrinsics topic (default: matches the image "
                                               "topic)")


def add_workspace_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workspace", "-w", type=Path, default=DEFAULT_WORKSPACE,
                   help=f"workspace folder (default: {DEFAULT_WORKSPACE}, or $VENTURA_WORKSPACE)")


def topic_kwargs(args: argparse.Namespace) -> dict:
    return dict(image_topic=args.image_topic, pose_topic=args.pose_topic,
                camera_info_topic=args.camera_info_topic)


# -- info ---------------------------------------------------------------------------------------
@command("info", "summarise a recording (format, topics, frames, fps, intrinsics, poses)")
def _info_args(p: argparse.ArgumentParser) -> Command:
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

    return run


# -- convert ------------------------------------------------------------------------------------
@command("convert", "convert any supported recording to ROS 2 MCAP")
def _convert_args(p: argparse.ArgumentParser) -> Command:
    p.add_argument("path", type=Path, metavar="PATH", help="input recording")
    p.add_argument("out", type=Path, metavar="OUT.mcap", help="output MCAP file")
    add_topic_args(p)

    def run(args: argparse.Namespace) -> int:
        from ventura_viz.io import open_recording
        from ventura_viz.io.mcap_writer import write_recording

        if args.out.suffix != ".mcap":
            raise VenturaError("output must end in .mcap", args.out)
        rec = open_recording(args.path, **topic_kwargs(args))
        out = write_recording(rec, args.out, progress=True)
        print(f"wrote {out} ({len(rec)} frames)")
        return 0

    return run


def _load_plugins() -> None:
    """Verbs that live beside their subsystem register themselves on import."""
    import importlib

    for module in ("ventura_viz.sim.cli", "ventura_viz.store.cli", "ventura_viz.labels.cli",
                   "ventura_viz.app.cli", "ventura_viz.planner.cli"):
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name is None or not module.startswith(exc.name):
                raise


def build_parser() -> argparse.ArgumentParser:
    _load_plugins()
    parser = argparse.ArgumentParser(
        prog="ventura-viz",
        description="Turn robot logs into language-conditioned path-planning datasets: ingest, "
                    "auto-label, review in a web app, export, train and evaluate (VENTURA).")
    parser.add_argument("--version", action="version", version=f"ventura-viz {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    for name, (add_args, help_text) in _COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_run=add_args(p))
    return parser


def main(argv: list[str] | None = None) -> int:
    import sqlite3

    # File names need not be UTF-8: print them escaped rather than die on them.
    for stream in (sys.stdout, sys.stderr):
        if hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="backslashreplace")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except VenturaError as exc:
        print(f"ventura-viz: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ventura-viz: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except OSError as exc:  # expected on a full disk, an unreadable file, a too-long name
        print(f"ventura-viz: error: {describe_os_error(exc)}", file=sys.stderr)
        return 2
    except sqlite3.Error as exc:  # outside the store's own translation
        print(f"ventura-viz: error: label database: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

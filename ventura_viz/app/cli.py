"""`ventura-viz app`: the labelling web app."""

from __future__ import annotations

import argparse
import ipaddress
import sys
from pathlib import Path

from ventura_viz.cli import add_workspace_arg, command


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@command("app", "the labelling web app: scrub, see tracks and masks, correct, caption, export, plan")
def _app_args(p: argparse.ArgumentParser):
    p.add_argument("paths", nargs="*", type=Path, metavar="PATH",
                   help="recordings or folders to register (auto-labelled if unlabelled)")
    add_workspace_arg(p)
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1; anything else is reachable from "
                        "the network and prints a warning)")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080)")
    p.add_argument("--no-autolabel", action="store_true",
                   help="do not auto-label unlabelled recordings at start")
    p.add_argument("--planner", type=Path, help="planner model folder (default: bundled)")
    p.add_argument("--grounding", type=Path, help="grounding model folder (default: bundled)")

    def run(args: argparse.Namespace) -> int:
        from ventura_viz.app.server import LabelApp
        from ventura_viz.io import expand_paths

        if not is_loopback(args.host):
            print(f"warning: binding {args.host}: the app (and your labels) are reachable from "
                  "other machines; it has no authentication", file=sys.stderr)
        paths = expand_paths(args.paths) if args.paths else []
        app = LabelApp(workspace=args.workspace, host=args.host, port=args.port,
                       recordings=paths, autolabel=not args.no_autolabel,
                       planner_dir=args.planner, grounding_dir=args.grounding)
        print(f"ventura-viz app: {app.url}  (workspace {args.workspace}, Ctrl-C to stop)",
              flush=True)
        app.serve_forever()
        return 0

    return run

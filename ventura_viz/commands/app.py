"""`ventura-viz app`: the labelling web app."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ventura_viz.commands._args import (
    add_topic_args,
    add_workspace_arg,
    port_number,
    topic_kwargs,
)

NAME = "app"
HELP = "the labelling web app: scrub, see tracks and masks, correct, caption, export, plan"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("paths", nargs="*", type=Path, metavar="PATH",
                   help="recordings or folders to register (auto-labelled if unlabelled)")
    add_workspace_arg(p)
    add_topic_args(p, stored=True)
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1; any other address is reachable "
                        "from the network and then needs an access token, printed at start)")
    p.add_argument("--token", default=os.environ.get("VENTURA_APP_TOKEN"),
                   help="access token for a non-loopback --host (default: $VENTURA_APP_TOKEN, "
                        "else a new random one)")
    p.add_argument("--port", type=port_number, default=8080, help="port (default 8080; 0: any free one)")
    p.add_argument("--no-autolabel", action="store_true",
                   help="do not auto-label at start: neither the recordings given nor the "
                        "workspace's others that have no labels yet")
    p.add_argument("--planner", type=Path, help="planner model folder (default: bundled)")
    p.add_argument("--grounding", type=Path, help="grounding model folder (default: bundled)")


def run(args: argparse.Namespace) -> int:
    from ventura_viz.app.access import is_loopback
    from ventura_viz.app.server import LabelApp
    from ventura_viz.io import expand_paths

    paths = expand_paths(args.paths) if args.paths else []
    app = LabelApp(workspace=args.workspace, host=args.host, port=args.port, recordings=paths,
                   topics=topic_kwargs(args), autolabel=not args.no_autolabel,
                   planner_dir=args.planner, grounding_dir=args.grounding, token=args.token)
    if not is_loopback(args.host):
        print(f"note: {args.host} is reachable from other machines; the app asks for its "
              "access token (in the URL below; keep it private)", file=sys.stderr)
    print(f"ventura-viz app: {app.url}  (workspace {args.workspace}, Ctrl-C to stop)",
          flush=True)
    code = app.serve_forever()
    # Ctrl-C, SIGTERM or SIGHUP: the servers and the viewer are stopped. Leave without
    # interpreter exit, as commands.main does on Ctrl-C: with the background auto-labeller
    # still starting up, finalisation aborted (`terminate called without an active
    # exception`, status -6). The label store's writes are committed or rolled back.
    print(f"ventura-viz: {'interrupted' if code == 130 else 'terminated'}", file=sys.stderr)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)

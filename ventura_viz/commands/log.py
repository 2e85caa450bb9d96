"""`ventura-viz log`: a recording and all its labels as a Rerun recording."""

from __future__ import annotations

import argparse
from pathlib import Path

from ventura_viz.commands._args import add_topic_args, add_workspace_arg, topic_kwargs
from ventura_viz.errors import VenturaError

NAME = "log"
HELP = "write a recording and all its labels to a Rerun .rrd file"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", type=Path, metavar="PATH", help="recording")
    add_workspace_arg(p)
    p.add_argument("-o", "--out", type=Path, help="output .rrd (default: WS/rerun/NAME.rrd)")
    p.add_argument("--no-labels", action="store_true", help="log the recording only")
    add_topic_args(p, stored=True)


def run(args: argparse.Namespace) -> int:
    from ventura_viz.io import open_recording
    from ventura_viz.rerun_log import log_recording

    store = rid = None
    out = args.out
    if args.no_labels:
        rec = open_recording(args.path, **topic_kwargs(args))
    else:
        from ventura_viz.store.workspace import Workspace

        ws = Workspace(args.workspace)
        row = ws.store.register_recording(args.path, topics=topic_kwargs(args))
        rec = ws.open_recording(row.id)
        store, rid = ws.store, row.id
        out = out or ws.rerun_dir / f"{row.file_stem}.rrd"
    if out is None:
        raise VenturaError("--out is required with --no-labels")
    if out.suffix != ".rrd":
        raise VenturaError("output must end in .rrd", out)
    log_recording(rec, out, store=store, recording_id=rid, progress=True)
    print(f"wrote {out}  (open with: rerun {out})")
    return 0

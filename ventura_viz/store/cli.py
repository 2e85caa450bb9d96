"""Workspace verbs: `workspace` (register / list), `export`, `log` (Rerun)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ventura_viz.cli import add_workspace_arg, command
from ventura_viz.errors import VenturaError
from ventura_viz.store.label_store import PROVENANCES, REVIEW_STATUSES


@command("workspace", "register recordings in a workspace, list them, or mark review status")
def _workspace_args(p: argparse.ArgumentParser):
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    add = sub.add_parser("add", help="register recordings (folders are searched)")
    add.add_argument("paths", nargs="+", help="recordings or folders")
    ls = sub.add_parser("list", help="recordings with label and review counts")
    ls.add_argument("--json", action="store_true", help="JSON output")
    rv = sub.add_parser("review", help="set the review status of a frame range")
    rv.add_argument("recordings", nargs="+", metavar="RECORDING",
                    help="recording names, paths or ids (the same range in each)")
    rv.add_argument("--status", choices=REVIEW_STATUSES, default="accepted",
                    help="status to set (default accepted)")
    rv.add_argument("--frames", default="all", help="START:END inclusive, or 'all'")
    rv.add_argument("--note", default="", help="optional note")
    for q in (add, ls, rv):
        add_workspace_arg(q)

    def run(args: argparse.Namespace) -> int:
        from ventura_viz.io import expand_paths
        from ventura_viz.store.workspace import Workspace

        ws = Workspace(args.workspace)
        if args.action == "add":
            for path in expand_paths(args.paths):
                row = ws.store.register_recording(path)
                print(f"registered {row.name} ({row.frames} frames) as id {row.id}")
        elif args.action == "review":
            rows = [ws.store.find_recording(r) for r in args.recordings]
            ranges = [parse_range(args.frames, row.frames) for row in rows]  # all valid first
            with ws.store.transaction():
                for row, (start, end) in zip(rows, ranges):
                    ws.store.set_review(row.id, start, end, args.status, note=args.note)
            for row, (start, end) in zip(rows, ranges):
                print(f"{row.name}: frames {start}..{end} marked {args.status}")
        else:
            rows = []
            for r in ws.store.recordings():
                status = ws.store.review_status(r.id, r.frames)
                table = ws.store.mask_table(r.id)
                rows.append({"id": r.id, "name": r.name, "frames": r.frames,
                             "duration_s": round(r.duration_s, 2), "path": r.path,
                             "auto_masks": len(table["auto"]),
                             "edited_masks": len(table["edited"]),
                             "accepted": int((status == "accepted").sum()),
                             "rejected": int((status == "rejected").sum())})
            if args.json:
                print(json.dumps(rows))
            else:
                print(f"{'id':>3}  {'recording':<40} {'frames':>6} {'auto':>5} {'edited':>6} "
                      f"{'accepted':>8} {'rejected':>8}")
                for r in rows:
                    print(f"{r['id']:>3}  {r['name']:<40} {r['frames']:>6} {r['auto_masks']:>5} "
                          f"{r['edited_masks']:>6} {r['accepted']:>8} {r['rejected']:>8}")
        return 0

    return run


def parse_range(text: str, frames: int) -> tuple[int, int]:
    if text == "all":
        return 0, frames - 1
    try:
        a, b = text.split(":")
        start, end = int(a or 0), int(b) if b else frames - 1
    except ValueError:
        raise VenturaError(f"frame range {text!r} must be START:END or 'all'") from None
    if not 0 <= start <= end < frames:
        raise VenturaError(f"frame range {text!r} is outside 0..{frames - 1}")
    return start, end


@command("export", "export a curated dataset (ventura Parquet, GNM, or MCAP with labels)")
def _export_args(p: argparse.ArgumentParser):
    add_workspace_arg(p)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--format", choices=["ventura", "gnm", "mcap"], default="ventura",
                   help="ventura: images/, masks/, samples.parquet, dataset.json (default); "
                        "gnm: GNM/NoMaD/LeLaN trajectory folders; mcap: recordings with label "
                        "channels")
    p.add_argument("--status", nargs="+", choices=REVIEW_STATUSES, default=["accepted"],
                   help="review statuses to include (default: accepted)")
    p.add_argument("--task-types", nargs="+", help="only these task types")
    p.add_argument("--recordings", nargs="+", help="only these recordings (names or ids)")
    p.add_argument("--split", nargs=3, type=float, default=[0.8, 0.1, 0.1],
                   metavar=("TRAIN", "VAL", "TEST"), help="split fractions by recording")
    p.add_argument("--seed", type=int, default=0, help="split seed")
    p.add_argument("--mask-source", choices=("label",) + PROVENANCES, default="label",
                   help="label = edited mask, else auto (default)")
    p.add_argument("--stride", type=int, default=1, help="export every n-th frame")
    p.add_argument("--overwrite", action="store_true", help="replace an existing export")

    def run(args: argparse.Namespace) -> int:
        from ventura_viz.store.export import ExportOptions, export_dataset
        from ventura_viz.store.workspace import Workspace

        ws = Workspace(args.workspace, create=False)
        opts = ExportOptions(format=args.format, statuses=tuple(args.status),
                             task_types=tuple(args.task_types) if args.task_types else None,
                             recordings=tuple(args.recordings) if args.recordings else None,
                             fractions=tuple(args.split), seed=args.seed,
                             mask_source=args.mask_source, stride=args.stride)
        res = export_dataset(ws, args.out, opts, overwrite=args.overwrite, progress=True)
        print(f"exported {res.samples} samples ({res.format}) to {res.path}")
        for split, n in sorted(res.counts["split"].items()):
            print(f"  {split:<6} {n}")
        for task, n in sorted(res.counts["task_type"].items()):
            print(f"  {task:<20} {n}")
        return 0

    return run


@command("log", "write a recording and all its labels to a Rerun .rrd file")
def _log_args(p: argparse.ArgumentParser):
    p.add_argument("path", type=Path, metavar="PATH", help="recording")
    add_workspace_arg(p)
    p.add_argument("-o", "--out", type=Path, help="output .rrd (default: WS/rerun/NAME.rrd)")
    p.add_argument("--no-labels", action="store_true", help="log the recording only")

    def run(args: argparse.Namespace) -> int:
        from ventura_viz.io import open_recording
        from ventura_viz.rerun_log import log_recording

        rec = open_recording(args.path)
        store = rid = None
        out = args.out
        if not args.no_labels:
            from ventura_viz.store.workspace import Workspace

            ws = Workspace(args.workspace)
            row = ws.store.register_recording(args.path, rec)
            store, rid = ws.store, row.id
            out = out or ws.rerun_dir / f"{Path(row.name).stem}.rrd"
        if out is None:
            raise VenturaError("--out is required with --no-labels")
        if out.suffix != ".rrd":
            raise VenturaError("output must end in .rrd", out)
        log_recording(rec, out, store=store, recording_id=rid, progress=True)
        print(f"wrote {out}  (open with: rerun {out})")
        return 0

    return run

"""`ventura-viz workspace`: register, list, review, crumbs, undo/redo, check, back up, recover."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ventura_viz.commands._args import (
    add_topic_args,
    add_workspace_arg,
    finite_float,
    nonnegative_int,
    parse_range,
    topic_kwargs,
)
from ventura_viz.errors import VenturaError
from ventura_viz.vocab import REVIEW_STATUSES

NAME = "workspace"
HELP = "manage a workspace: register, list, review, crumbs, undo/redo, check, back up, recover"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    add = sub.add_parser("add", help="register recordings (folders are searched)")
    add.add_argument("paths", nargs="+", help="recordings or folders")
    add_topic_args(add, stored=True)
    ls = sub.add_parser("list", help="recordings with label and review counts")
    ls.add_argument("--json", action="store_true", help="JSON output")
    rv = sub.add_parser("review", help="set the review status of a frame range")
    rv.add_argument("recordings", nargs="+", metavar="RECORDING",
                    help="recording names, paths or ids (the same range in each)")
    rv.add_argument("--status", choices=REVIEW_STATUSES, default="accepted",
                    help="status to set (default accepted)")
    rv.add_argument("--frames", default="all",
                    help="START:END inclusive, or 'all' (default: the whole recording)")
    rv.add_argument("--note", default="", help="optional note")
    cr = sub.add_parser("crumbs", help="count a recording's breadcrumbs")
    cr.add_argument("recording", metavar="RECORDING", help="name, path or id")
    cr.add_argument("--frame", type=nonnegative_int, help="also count the crumbs this frame sees")
    dc = sub.add_parser("delete-crumbs", help="delete the crumbs a frame sees inside a "
                                              "rectangle and refit the frames they touched "
                                              "(one undoable action)")
    dc.add_argument("recording", metavar="RECORDING", help="name, path or id")
    dc.add_argument("--frame", type=nonnegative_int, required=True, help="the frame the rectangle is on")
    dc.add_argument("--rect", type=finite_float, nargs=4, required=True,
                    metavar=("X0", "Y0", "X1", "Y1"), help="pixel rectangle")
    history = {}
    for verb, text in (("undo", "undo the latest edit of a recording"),
                       ("redo", "redo the edit undone last")):
        history[verb] = h = sub.add_parser(verb, help=text)
        h.add_argument("recording", metavar="RECORDING", help="name, path or id")
    ck = sub.add_parser("check", help="check the label database for damage (writes nothing)")
    bk = sub.add_parser("backup", help="copy the label database to WS/backups/ (safe while "
                                       "the app runs)")
    rc = sub.add_parser("recover", help="replace a damaged label database by a recovered one "
                                        "(the damaged file is kept beside it); stop the app "
                                        "and running jobs first")
    rc.add_argument("--from-backup", nargs="?", const="latest", metavar="FILE",
                    help="restore a backup (default: the newest in WS/backups/)")
    rc.add_argument("--empty", action="store_true",
                    help="start with an empty database (when nothing can be recovered)")
    rc.add_argument("--force", action="store_true",
                    help="with --from-backup / --empty: replace even a healthy database (it is "
                         "kept beside it as labels.sqlite.replaced-TIME)")
    rc.add_argument("--method", choices=("auto", "sqlite", "salvage"), default="auto",
                    help="auto: SQLite's .recover when the sqlite3 program is installed, else "
                         "salvage the readable rows")
    for q in (cr, dc, history["undo"], history["redo"], ck, bk, rc):
        q.add_argument("--json", action="store_true", help="JSON output")
    for q in (add, ls, rv, cr, dc, history["undo"], history["redo"], ck, bk, rc):
        add_workspace_arg(q)
    for action in sub._choices_actions:  # each sub-verb's --help opens with its one line
        sub.choices[action.dest].description = action.help


def run(args: argparse.Namespace) -> int:
    if args.action in ("check", "recover"):
        return _repair(args)
    from ventura_viz.io import expand_paths
    from ventura_viz.store.workspace import Workspace

    ws = Workspace(args.workspace, create=args.action == "add")
    if args.action == "add":
        for path in expand_paths(args.paths):
            row = ws.store.register_recording(path, topics=topic_kwargs(args))
            print(f"{row.name}: id {row.id}, {row.frames} frames, at {row.path}")
    elif args.action == "review":
        rows = [ws.store.find_recording(r) for r in args.recordings]
        ranges = [parse_range(args.frames, row.frames, row.name) for row in rows]  # all valid first
        with ws.store.transaction():
            for row, (start, end) in zip(rows, ranges):
                ws.store.set_review(row.id, start, end, args.status, note=args.note)
        for row, (start, end) in zip(rows, ranges):
            print(f"{row.name}: frames {start}..{end} marked {args.status}")
    elif args.action == "crumbs":
        row = ws.store.find_recording(args.recording)
        out = ws.store.crumb_counts(row.id, args.frame)
        _emit(args, out, f"{row.name}: {out['crumbs']} crumbs, {out['enabled']} enabled, "
                         f"{out['frames_with_crumbs']} frames see crumbs"
              + (f", {out['visible_at_frame']} at frame {args.frame}"
                 if args.frame is not None else ""))
    elif args.action == "delete-crumbs":
        row = ws.store.find_recording(args.recording)
        out = ws.store.delete_crumbs_in_rect(row.id, args.frame, tuple(args.rect))
        frames = out.pop("frames")
        _emit(args, out, f"{row.name}: deleted {out['deleted']} crumbs, refit "
                         f"{out['refit_frames']} frames"
              + (f" ({frames[0]}..{frames[-1]})" if frames else ""))
    elif args.action in ("undo", "redo"):
        row = ws.store.find_recording(args.recording)
        got = (ws.store.undo if args.action == "undo" else ws.store.redo)(row.id)
        past = "undid" if args.action == "undo" else "redid"
        if got is None:
            _emit(args, {"action": None, "frames": [], "ranges": [], "tables": []},
                  f"{row.name}: nothing to {args.action}")
        else:
            where = (f" on frames {_frames_text(got['frames'])}" if got["frames"] else "")
            where += "".join(f" on frames {a}..{b}" for a, b in got["ranges"])
            _emit(args, got, f"{row.name}: {past} {got['action']!r}{where}")
    elif args.action == "backup":
        import time

        from ventura_viz.store.repair import backup_store

        dest = backup_store(ws.db_path, ws.backups_dir /
                            f"labels-{time.strftime('%Y%m%d-%H%M%S')}.sqlite")
        _emit(args, {"backup": str(dest)}, f"backed up the label database to {dest}")
    else:
        rows = []
        for r in ws.store.recordings():
            status = ws.store.review_status(r.id, r.frames)
            table = ws.store.mask_table(r.id)
            rows.append({"id": r.id, "name": r.name, "frames": r.frames,
                         "duration_s": round(r.duration_s, 2), "path": r.path,
                         "auto_masks": len(table["auto"]),
                         "auto_ok": sum(1 for v in table["auto"].values() if v["success"]),
                         "edited_masks": len(table["edited"]),
                         "propagated_masks": len(table["propagated"]),
                         # failed auto labels nobody has fixed (edited or carried on)
                         "failed_unfixed": sum(1 for f, v in table["auto"].items()
                                               if not v["success"] and f not in table["edited"]
                                               and f not in table["propagated"]),
                         "accepted": int((status == "accepted").sum()),
                         "rejected": int((status == "rejected").sum())})
        if args.json:
            print(json.dumps(rows))
        else:
            # "to fix": failed auto labels with neither an edited nor a carried-on mask
            print(f"{'id':>3}  {'recording':<40} {'frames':>6} {'auto-ok':>7} {'failed':>6} "
                  f"{'to fix':>6} {'edited':>6} {'carried':>7} {'accepted':>8} {'rejected':>8}")
            for r in rows:
                print(f"{r['id']:>3}  {r['name']:<40} {r['frames']:>6} {r['auto_ok']:>7} "
                      f"{r['auto_masks'] - r['auto_ok']:>6} {r['failed_unfixed']:>6} "
                      f"{r['edited_masks']:>6} {r['propagated_masks']:>7} "
                      f"{r['accepted']:>8} {r['rejected']:>8}")
    return 0


def _emit(args: argparse.Namespace, data: dict, text: str) -> None:
    print(json.dumps(data) if getattr(args, "json", False) else text)


def _frames_text(frames: list[int]) -> str:
    if len(frames) <= 6:
        return ", ".join(map(str, frames))
    return f"{frames[0]}..{frames[-1]} ({len(frames)} frames)"


def _repair(args: argparse.Namespace) -> int:
    """`workspace check` / `recover`: they must work on a database the store refuses to open."""
    from ventura_viz.store.repair import check_store, recover_store

    root = Path(args.workspace)
    if not (root / "workspace.json").exists() and not (root / "labels.sqlite").exists():
        raise VenturaError("not a ventura-viz workspace (no workspace.json)", root)
    if args.action == "check":
        out = check_store(root / "labels.sqlite")
        if args.json:
            print(json.dumps(out))
        else:
            wal = (f", plus {out['wal_bytes']} in its write-ahead log" if out["wal_bytes"]
                   else "")
            print(f"{out['path']}: {'ok' if out['ok'] else 'DAMAGED'} "
                  f"({out['size_bytes']} bytes{wal}, schema {out['schema_version']})")
            for problem in out["problems"][:20]:
                print(f"  problem: {problem}")
            for table, n in out["rows"].items():
                print(f"  {table:<18} {n}")
            if not out["ok"] and out["size_bytes"] == 0:
                print(f"  restore a backup: ventura-viz workspace recover -w {root} "
                      "--from-backup, or start afresh: ... recover --empty (the file is kept)")
            elif not out["ok"]:
                print("  recover with: ventura-viz workspace recover -w "
                      f"{root} (the damaged file is kept)")
        return 0 if out["ok"] else 1
    out = recover_store(root, from_backup=args.from_backup, empty=args.empty,
                        method=args.method, force=args.force)
    if args.json:
        print(json.dumps(out))
    else:
        print(f"recovered the label database ({out['method']})"
              + (f"; the {'replaced' if 'replaced' in str(out['kept_damaged_file']) else 'damaged'}"
                 f" file is kept as {out['kept_damaged_file']}"
                 if out["kept_damaged_file"] else ""))
        for table, t in out["tables"].items():
            lost = t.get("rows_lost")
            print(f"  {table:<18} {t['rows']} rows"
                  + (f", {lost} lost" if lost else "")
                  + (" (the damaged table did not say how many it held)"
                     if "rows_before" in t and t["rows_before"] is None else ""))
        print(f"  check: {'ok' if out['check']['ok'] else 'still damaged'}")
    return 0 if out["check"]["ok"] else 1

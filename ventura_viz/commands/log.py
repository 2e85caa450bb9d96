"""`ventura-viz log`: a recording and all its labels as a Rerun recording."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ventura_viz.commands._args import (
    add_topic_args,
    add_workspace_arg,
    nonnegative_int,
    topic_kwargs,
)
from ventura_viz.errors import VenturaError

NAME = "log"
HELP = "write a recording and all its labels to a Rerun .rrd file (and stream or serve it)"

DEFAULT_VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"

# rerun's standard script options (`rr.script_add_args`), with what they do here.
RERUN_HELP = {
    "headless": "write the .rrd only (the default here: nothing is spawned or streamed to)",
    "connect": "also stream to a running Rerun viewer (`rerun`), at --url or "
               f"{DEFAULT_VIEWER_URL}",
    "serve": "serve Rerun's web viewer on 127.0.0.1 (its address is printed first), stream "
             "the recording to it while the .rrd is written, and keep serving until Ctrl-C",
    "url": "the viewer --connect streams to",
    "save": "the .rrd to write (the same as --out)",
    "stdout": "write the .rrd to standard output as well (pipe it into `rerun -`); the "
              "workspace's .rrd is still written (with --no-labels and no --out, only standard "
              "output); messages go to standard error",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", type=Path, metavar="PATH", help="recording")
    add_workspace_arg(p)
    p.add_argument("-o", "--out", type=Path,
                   help="output .rrd (default: WS/rerun/NAME.rrd); missing folders are made")
    p.add_argument("--no-labels", action="store_true",
                   help="log the recording only, no workspace (needs --out, --save or "
                        "--stdout)")
    p.add_argument("--all-crumbs", action="store_true",
                   help="log every breadcrumb (default: 5 across the footprint of every other "
                        "drop, which keeps the file about the size of the camera stream)")
    p.add_argument("--crumb-trails", type=nonnegative_int, default=0, metavar="FRAMES",
                   help="draw each crumb's trail over this many frames towards its drop "
                        "(default 0: none; trails repeat later frames' positions)")
    p.add_argument("--filled-masks", action="store_true",
                   help="log masks as filled class images (default: outlines, a fraction of "
                        "the bytes, and layers that do not hide each other)")
    add_topic_args(p, stored=True)


def add_heavy_arguments(p: argparse.ArgumentParser) -> None:
    import rerun as rr

    group = p.add_argument_group("Rerun's standard options")
    before = set(id(a) for a in p._actions)
    rr.script_add_args(group)
    for action in p._actions:
        if id(action) not in before and action.dest in RERUN_HELP:
            action.help = RERUN_HELP[action.dest]


def run(args: argparse.Namespace) -> int:
    out = args.out
    for name in RERUN_HELP:   # when run without the heavy options (a library call)
        if not hasattr(args, name):
            setattr(args, name, None)
    if args.save is not None:
        save = Path(args.save)
        if out is not None and out != save:
            raise VenturaError(f"--out {out} and --save {save} name different files")
        out = save
    if sum(bool(x) for x in (args.serve, args.stdout)) > 1:
        raise VenturaError("--serve and --stdout exclude each other")
    if args.serve and args.connect:
        raise VenturaError("--serve starts a viewer of its own; --connect streams to one "
                           "already running: give one of them")
    if args.url and not args.connect:
        raise VenturaError("--url needs --connect")
    if args.headless and (args.serve or args.connect):
        raise VenturaError("--headless writes the .rrd only: leave it out to "
                           f"{'serve' if args.serve else 'stream'} the recording")
    if args.stdout and sys.stdout.isatty():
        raise VenturaError("--stdout writes the binary recording to standard output: pipe it "
                           "into `rerun -` or a file")
    if args.no_labels and (args.all_crumbs or args.crumb_trails or args.filled_masks):
        raise VenturaError("--no-labels logs no labels: --all-crumbs, --crumb-trails and "
                           "--filled-masks need labels")
    viewer = None
    if args.connect:
        viewer = check_viewer(args.url or DEFAULT_VIEWER_URL)   # before any work
    tmp_for_stdout = None
    if args.stdout and out is None and args.no_labels:
        import tempfile

        tmp_for_stdout = Path(tempfile.mkdtemp(prefix="ventura-log-")) / "out.rrd"
        out = tmp_for_stdout
    try:
        return _log(args, out, viewer, tmp_for_stdout)
    finally:   # whatever happened, the stand-in file for standard output goes
        if tmp_for_stdout is not None:
            import shutil

            shutil.rmtree(tmp_for_stdout.parent, ignore_errors=True)


def _log(args: argparse.Namespace, out: Path | None, viewer: str | None,
         tmp_for_stdout: Path | None) -> int:
    from ventura_viz.io import open_recording
    from ventura_viz.rerun_log import check_output, log_recording

    store = rid = None
    if args.no_labels:
        if out is None:
            raise VenturaError("--no-labels needs --out, --save or --stdout")
        check_output(out)
        rec = open_recording(args.path, **topic_kwargs(args))
    else:
        from ventura_viz.store.workspace import DB_NAME, MARKER, Workspace

        if out is not None:
            check_output(out)
        # Labels come from a workspace that exists: a mistyped -w made a new, empty one and
        # logged the recording without a word about its labels (review).
        # (A workspace that lost its database is Workspace's own error, not this one.)
        root = Path(args.workspace)
        if not (root / DB_NAME).exists() and not (root / MARKER).exists():
            raise VenturaError("no workspace here: give the workspace the recording was "
                               "labelled in (-w), auto-label it into one first (ventura-viz "
                               "autolabel PATH -w WS), or log the recording alone "
                               "(--no-labels --out FILE)", args.workspace)
        ws = Workspace(args.workspace, create=False)
        row = ws.store.register_recording(args.path, topics=topic_kwargs(args))
        if not ws.store.has_track_set(row.id) and not any(ws.store.mask_table(row.id).values()):
            print(f"note: {row.name} has no labels in {ws.root} (it is now registered there); "
                  f"it is logged without them: auto-label it with `ventura-viz autolabel "
                  f"{args.path} -w {ws.root}`", file=sys.stderr)
        rec = ws.open_recording(row.id)
        store, rid = ws.store, row.id
        out = check_output(out or ws.rerun_dir / f"{row.file_stem}.rrd")
    say = sys.stderr if args.stdout else sys.stdout
    server = None
    if args.serve:   # up before the work, so the viewer fills in while the file is written
        server = WebViewer(out).start()
        viewer = server.grpc_url
    sinks = ()
    if viewer is not None:
        import rerun as rr

        try:
            sinks = (rr.GrpcSink(viewer),)
        except (RuntimeError, ValueError) as exc:
            if server is not None:
                server.stop()
            raise VenturaError(f"--url {viewer!r}: {exc}") from None
    try:
        log_recording(rec, out, store=store, recording_id=rid, progress=True,
                      all_crumbs=args.all_crumbs, crumb_trails=args.crumb_trails,
                      filled_masks=args.filled_masks, extra_sinks=sinks)
    except BaseException:
        if server is not None:
            server.stop()
        raise
    if args.stdout:
        if tmp_for_stdout is None:
            print(f"wrote {out}", file=say, flush=True)
        with open(out, "rb") as f:
            while chunk := f.read(1 << 20):
                sys.stdout.buffer.write(chunk)
        sys.stdout.buffer.flush()
        return 0
    print(f"wrote {out}  (open with: rerun {out})", file=say)
    if args.connect:
        print(f"streamed to the viewer at {args.url or DEFAULT_VIEWER_URL}", file=say)
    if server is not None:
        print(f"still serving it at {server.web_url}  (Ctrl-C stops)", file=say, flush=True)
        return server.wait()
    return 0


def check_viewer(url: str, timeout: float = 5.0) -> str:
    """A viewer URL Rerun can stream to (rerun+http(s)://HOST:PORT/proxy), with something
    listening there: otherwise Rerun's sink retries for seconds and then fails the whole log
    with a traceback."""
    import urllib.parse

    from ventura_viz.net import unreachable

    u = urllib.parse.urlsplit(url)
    if u.scheme not in ("rerun", "rerun+http", "rerun+https") or not u.hostname:
        raise VenturaError(f"--url {url!r}: give a Rerun viewer address like "
                           f"{DEFAULT_VIEWER_URL}")
    try:
        port = u.port or (443 if u.scheme == "rerun+https" else 9876)
    except ValueError:
        raise VenturaError(f"--url {url!r}: the port is not a number") from None
    reason = unreachable(u.hostname, port, timeout)
    if reason:
        raise VenturaError(f"--connect: no Rerun viewer at {url} ({reason}); start one with "
                           "`rerun` (it listens on port 9876), or leave out --connect")
    return url


class WebViewer:
    """Rerun's own web viewer and gRPC server, bound to 127.0.0.1, that the SDK streams to
    (`--serve`). The server keeps what it was sent for viewers that open the page later."""

    def __init__(self, rrd: Path):
        self.rrd = rrd
        self.proc = None

    def start(self) -> "WebViewer":
        import subprocess
        import urllib.parse

        from ventura_viz.net import free_port, wait_for_port
        from ventura_viz.rerun_log import rerun_binary
        from ventura_viz.procs import die_with_parent

        web, grpc = free_port(), free_port()
        self.proc = subprocess.Popen([rerun_binary(), "--serve-web", "--bind", "127.0.0.1",
                                      "--web-viewer-port", str(web), "--port", str(grpc)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     preexec_fn=die_with_parent)
        try:
            wait_for_port(web, self.proc)
            wait_for_port(grpc, self.proc)
        except BaseException:
            self.stop()
            raise
        if self.proc.poll() is not None:
            raise VenturaError("Rerun's web viewer did not start (`rerun --serve-web`)",
                               self.rrd)
        self.grpc_url = f"rerun+http://127.0.0.1:{grpc}/proxy"
        self.web_url = (f"http://127.0.0.1:{web}/?url="
                        + urllib.parse.quote(self.grpc_url, safe=""))
        print(f"serving on 127.0.0.1: {self.web_url}", flush=True)
        return self

    def wait(self) -> int:
        try:
            self.proc.wait()
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()
        return 0

    def stop(self) -> None:
        from ventura_viz.procs import stop_child

        stop_child(self.proc)

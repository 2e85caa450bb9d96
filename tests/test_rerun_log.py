"""Rerun recordings read back: images, masks, crumbs, waypoints and captions survive."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import as_at_a_terminal, run_cli


def read_columns(path, contents):
    from rerun.chunk import RrdReader

    store = RrdReader(path).stream().collect()
    return store.reader(index="frame", contents=contents).to_pandas()


def test_log_cli_writes_verified_rrd_with_labels(labelled_workspace, episodes_dir, tmp_path):
    ws = labelled_workspace
    rec_path = sorted(episodes_dir.glob("*.mcap"))[0]
    row = ws.store.find_recording(rec_path)
    ws.store.set_mask(row.id, 3, np.ones((120, 160), bool))
    out = tmp_path / "ep.rrd"
    run_cli("log", rec_path, "-w", ws.root, "-o", out, check=True)
    rerun = Path(sys.executable).with_name("rerun")
    verify = subprocess.run([str(rerun), "rrd", "verify", str(out)], capture_output=True)
    assert verify.returncode == 0, verify.stderr

    df = read_columns(out, ["/world/**", "/captions"])
    cols = set(df.columns)
    cam = "/world/robot/camera"
    for col in (f"{cam}/image:EncodedImage:blob", f"{cam}/mask_auto:LineStrips2D:strips",
                f"{cam}/mask_ground_truth:LineStrips2D:strips",
                f"{cam}/mask_edited:LineStrips2D:strips",
                f"{cam}/crumbs:Points2D:positions", "/world/robot/waypoints:LineStrips3D:strips",
                "/captions:TextDocument:text", "/world/robot:Transform3D:translation"):
        assert col in cols, col
    n = ws.store.recording(row.id).frames
    images = df[f"{cam}/image:EncodedImage:blob"].dropna()
    assert len(images) == n
    # the JPEG bytes are stored as logged (no re-encoding)
    from ventura_viz.io import open_recording

    rec = open_recording(rec_path)
    blob = bytes(np.asarray(images.iloc[5][0], np.uint8))
    assert blob == bytes(rec.encoded(int(df["frame"][images.index[5]])).data)
    crumbs = df[f"{cam}/crumbs:Points2D:positions"].dropna()
    assert len(crumbs) > n // 2
    texts = df["/captions:TextDocument:text"].dropna()
    assert any("go to" in str(t) or "drive" in str(t) or "head" in str(t) or "navigate" in str(t)
               or "move" in str(t) for t in texts)


def _fill(strips, shape) -> np.ndarray:
    import cv2

    canvas = np.zeros(shape, np.uint8)
    polys = [np.round(np.array([np.asarray(p, np.float32) for p in s]) - 0.5).astype(np.int32)
             for s in strips]
    cv2.fillPoly(canvas, polys, 1)   # even-odd: holes come out as holes
    return canvas > 0


def test_masks_as_outlines_redraw_the_mask_and_crumbs_are_thinned(labelled_workspace,
                                                                  episodes_dir, tmp_path):
    from ventura_viz.metrics import mask_iou
    from ventura_viz.rerun_log import CRUMB_CLASS_BASE, rerun_crumbs_at

    ws = labelled_workspace
    rec_path = sorted(episodes_dir.glob("*.mcap"))[0]
    row = ws.store.find_recording(rec_path)
    hole = np.zeros((120, 160), bool)
    hole[20:100, 30:130] = True
    hole[50:70, 60:100] = False          # a mask with a hole
    ws.store.set_mask(row.id, 4, hole)
    thin, full = tmp_path / "thin.rrd", tmp_path / "all.rrd"
    run_cli("log", rec_path, "-w", ws.root, "-o", thin, check=True)
    run_cli("log", rec_path, "-w", ws.root, "-o", full, "--all-crumbs", "--filled-masks",
            check=True)
    cam = "/world/robot/camera"
    df = read_columns(thin, ["/world/**"])
    ious = []
    for _, r in df[["frame", f"{cam}/mask_auto:LineStrips2D:strips"]].dropna().iterrows():
        f = int(r["frame"])
        mask, _, quality = ws.store.get_mask(row.id, f, "auto")
        if quality.get("success") and mask.mean() > 0.02:
            ious.append(mask_iou(_fill(r.iloc[1], mask.shape), mask))
    assert len(ious) > 20 and np.median(ious) > 0.95, np.median(ious)
    edited = df[df["frame"] == 4][f"{cam}/mask_edited:LineStrips2D:strips"].dropna().iloc[0]
    assert mask_iou(_fill(edited, hole.shape), hole) > 0.97
    # Crumbs: a thinned, drop-time-classed set by default; every visible crumb with
    # --all-crumbs (and filled class images for the masks).
    crumbs = ws.store.latest_track_set(row.id).crumbs
    dfa = read_columns(full, ["/world/**"])
    assert f"{cam}/mask_auto:SegmentationImage:buffer" in dfa.columns
    col = f"{cam}/crumbs:Points2D:positions"
    f = int(df["frame"][df[col].dropna().index[len(df[col].dropna()) // 2]])
    n_thin = len(df[df["frame"] == f][col].dropna().iloc[0])
    n_all = len(dfa[dfa["frame"] == f][col].dropna().iloc[0])
    assert n_all == len(crumbs.at_frame(f)[0])
    assert 0 < n_thin < n_all / 3
    classes = df[df["frame"] == f][f"{cam}/crumbs:Points2D:class_ids"].dropna().iloc[0]
    assert np.all(np.asarray(classes) >= CRUMB_CLASS_BASE)
    pos, cls, _ = rerun_crumbs_at(crumbs, f, row.frames)
    assert len(pos) == n_all and len(cls) == n_all


def test_mp4_goes_in_as_a_video_asset_with_frame_references(make_mp4, tmp_path):
    clip = make_mp4(n=30)
    out = tmp_path / "clip.rrd"
    run_cli("log", clip, "--no-labels", "-o", out, check=True)
    cam = "/world/robot/camera"
    df = read_columns(out, ["/world/**"])
    assert f"{cam}/image:EncodedImage:blob" not in df.columns
    refs = df[f"{cam}/image:VideoFrameReference:timestamp"].dropna()
    assert len(refs) == 30
    # The file itself (plus the recording's fixed ~80 KB: blueprint, annotation context), not
    # 30 re-encoded images.
    images = tmp_path / "as_images.rrd"
    from ventura_viz.io import open_recording
    from ventura_viz.rerun_log import RerunFile

    rec = open_recording(clip)
    with RerunFile(images) as rf:
        for i in range(len(rec)):
            rf.set_frame(i, int(rec.timestamps_ns[i]))
            rf.log_frame(rec, i)
    assert out.stat().st_size < images.stat().st_size
    assert out.stat().st_size < clip.stat().st_size + 100_000


def test_log_connect_streams_to_a_viewer_and_fails_clearly_without_one(labelled_workspace,
                                                                       episodes_dir, tmp_path):
    import socket
    import time

    from ventura_viz.rerun_log import rerun_binary

    ws = labelled_workspace
    rec_path = sorted(episodes_dir.glob("*.mcap"))[0]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    out = tmp_path / "ep.rrd"
    # nobody listening: one clear line, before any work, and no file or temp file left
    proc = run_cli("log", rec_path, "-w", ws.root, "-o", out, "--connect", "--url", url,
                   timeout=120)
    assert proc.returncode == 2 and "no Rerun viewer at" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and not list(tmp_path.glob("*.rrd*")) and \
        not list(tmp_path.glob(".rrd-*"))
    proc = run_cli("log", rec_path, "-w", ws.root, "-o", out, "--connect", "--url", "notaurl")
    assert proc.returncode == 2 and "give a Rerun viewer address" in proc.stderr, proc.stderr
    # a real (headless) viewer: the file is written and the stream goes to it
    viewer = subprocess.Popen([rerun_binary(), "--serve-grpc", "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        while time.time() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.3)
        proc = run_cli("log", rec_path, "-w", ws.root, "-o", out, "--connect", "--url", url,
                       timeout=300)
        assert proc.returncode == 0, proc.stderr
        assert f"streamed to the viewer at {url}" in proc.stdout and out.exists()
    finally:
        viewer.terminate()
        viewer.wait(timeout=30)


def test_log_serve_streams_to_its_own_web_viewer_on_loopback(labelled_workspace, episodes_dir,
                                                             tmp_path):
    """`--serve`: Rerun's web viewer is up (on 127.0.0.1) before the work, the recording
    streams to it while the .rrd is written, and a viewer that connects afterwards still gets
    every frame; Ctrl-C stops the server."""
    import signal
    import socket
    import time
    import urllib.parse
    import urllib.request

    from ventura_viz.net import free_port
    from ventura_viz.rerun_log import rerun_binary

    ws = labelled_workspace
    rec_path = sorted(episodes_dir.glob("*.mcap"))[0]
    out = tmp_path / "ep.rrd"
    exe = Path(sys.executable).with_name("ventura-viz")
    proc = subprocess.Popen([str(exe), "log", str(rec_path), "-w", str(ws.root), "-o", str(out),
                             "--serve"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=as_at_a_terminal)
    client = None
    try:
        first = proc.stdout.readline()
        assert first.startswith("serving on 127.0.0.1: http://127.0.0.1:"), first
        web = first.split(": ", 1)[1].strip()
        grpc = urllib.parse.unquote(web.split("?url=", 1)[1])
        assert grpc.startswith("rerun+http://127.0.0.1:")
        lines = [proc.stdout.readline() for _ in range(2)]
        assert lines[0].startswith(f"wrote {out}") and "still serving" in lines[1], lines
        assert urllib.request.urlopen(web.split("?")[0], timeout=10).status == 200
        port = int(urllib.parse.urlsplit(web).port)
        with socket.socket() as s:   # loopback only: not on the machine's other addresses
            addr = socket.gethostbyname(socket.gethostname())
            if not addr.startswith("127."):
                assert s.connect_ex((addr, port)) != 0
        # a viewer arriving late: the server kept the stream for it
        copy = tmp_path / "copy.rrd"
        client = subprocess.Popen([rerun_binary(), grpc, "--save", str(copy), "--bind",
                                   "127.0.0.1", "--port", str(free_port())],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        col = "/world/robot/camera/image:EncodedImage:blob"
        want = len(read_columns(out, ["/world/**"])[col].dropna())
        got, deadline = 0, time.time() + 90
        while time.time() < deadline and got < want:
            time.sleep(2)
            try:
                got = len(read_columns(copy, ["/world/**"])[col].dropna())
            except Exception:   # not written yet, or cut mid-chunk
                got = 0
        assert want > 0 and got == want, (got, want)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0, proc.stderr.read()
    finally:
        for p in (proc, client):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()


def test_crumbs_read_chunk_by_chunk_equal_the_whole_set(labelled_workspace):
    """The logger reads a track set a chunk at a time (memory flat in the recording's length):
    every frame sees the same crumbs, thinned the same way, as from the whole set, including
    crumbs a person deleted; chunks behind the frame are let go."""
    from ventura_viz.rerun_log import CrumbWindow, rerun_crumbs_at, thin_crumbs

    store = labelled_workspace.store
    row = max(store.recordings(), key=lambda r: r.frames)
    whole = store.latest_track_set(row.id)
    chunks = list(store.iter_track_chunks(row.id))
    assert len(chunks) >= 2, "the test needs a set stored in several chunks"
    disabled = whole.crumbs.disabled.copy()
    disabled[::7] = True                     # as if deleted in the app
    store.delete_crumbs_and_refit(row.id, whole.id, disabled, {})
    whole = store.latest_track_set(row.id).crumbs
    assert whole.disabled[::7].all()
    for thin in (True, False):
        keep_whole = thin_crumbs(whole) if thin else None
        window = CrumbWindow(store.iter_track_chunks(row.id), thin=thin)
        held, seen = [], 0
        for f in range(row.frames):
            visible, keep = window.at(f)
            got = rerun_crumbs_at(visible, f, row.frames, keep=keep)
            want = rerun_crumbs_at(whole, f, row.frames, keep=keep_whole)
            np.testing.assert_array_equal(got[0], want[0])
            np.testing.assert_array_equal(got[1], want[1])
            held.append(len(visible.seed_frame))
            seen += len(got[0])
        assert seen > 0
        assert held[-1] < len(whole.seed_frame)   # chunks behind the frame were let go


def test_a_flush_that_writes_nothing_is_given_up_not_waited_on_for_ever(tmp_path, monkeypatch):
    """Rerun's flush can stop returning for a reason other than a full disk; closing the
    recording then ends with a clear error and no temp file instead of a hang."""
    from ventura_viz import rerun_log
    from ventura_viz.errors import VenturaError

    rec = rerun_log.RerunFile(tmp_path / "stuck.rrd", application_id="stuck_flush_test")
    # shortened once the file writer is up: opening waits in the same steps, and 0.01 s steps
    # gave up on a start that was merely slow on a busy machine (seen once)
    monkeypatch.setattr(rerun_log, "FLUSH_STEP_S", 0.01)
    rec.log_scalar("/loss", 1.0)
    calls = []

    def never_done(timeout_sec):
        calls.append(timeout_sec)
        raise RuntimeError("flush timed out")

    monkeypatch.setattr(rec.stream, "flush", never_done)
    t0 = time.monotonic()
    with pytest.raises(VenturaError, match="wrote nothing"):
        rec.close()
    assert time.monotonic() - t0 < 10 and len(calls) >= rerun_log.STALLED_FLUSH_STEPS + 1
    assert os.listdir(tmp_path) == []

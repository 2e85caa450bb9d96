"""Exports whose images are re-encoded in worker processes (`--jobs`) or on a local Ray
cluster (`--ray`): the same files as the serial export, in order, whatever the writer skips."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from helpers import run_cli
from ventura_viz.datasets.export import ExportOptions, export_dataset
from ventura_viz.datasets.images import ParallelImages, SerialImages, make_engine
from ventura_viz.store import Workspace


@pytest.fixture
def video_workspace(make_mp4, tmp_path):
    """Two labelled mp4 clips (a source whose frames must be re-encoded), all accepted."""
    clips = [make_mp4("a.mp4", n=30), make_mp4("b.mp4", n=24)]
    ws_root = tmp_path / "ws"
    run_cli("autolabel", *clips, "-w", ws_root, "--tracker", "geometric", check=True)
    ws = Workspace(ws_root)
    for r in ws.store.recordings():
        ws.store.set_review(r.id, 0, r.frames - 1, "accepted")
    return ws


def files_of(root: Path) -> dict[str, bytes]:
    skip = {"dataset.json"}   # its creation time and options differ
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name not in skip}


def test_worker_processes_write_the_serial_export(video_workspace, tmp_path):
    ws = video_workspace
    for fmt in ("ventura", "gnm"):
        serial = export_dataset(ws, tmp_path / f"{fmt}_serial", ExportOptions(format=fmt))
        two = export_dataset(ws, tmp_path / f"{fmt}_jobs", ExportOptions(format=fmt), jobs=2)
        assert serial.samples == two.samples >= 10
        assert serial.left_out == two.left_out   # frames left out: the writer skips
        a, b = files_of(serial.path), files_of(two.path)
        assert a.keys() == b.keys() and a == b, fmt
    # re-encoded, not copied: the source is H.264
    assert any(k.endswith(".jpg") for k in a)


def test_pieces_come_back_in_order_whatever_the_writer_skips(video_workspace):
    """The writer skips planned frames (left out for their masks) and whole pieces; every
    frame it asks for is the serial bytes."""
    ws = video_workspace
    rows = sorted(ws.store.recordings(), key=lambda r: r.name)
    plan = [(r.id, str(ws.store.resolve_path(r.id)), ws.store.topics(r.id),
             list(range(0, r.frames, 2))) for r in rows]
    recs = {r.id: ws.open_recording(r.id) for r in rows}
    wanted = [(rows[0].id, f) for f in (0, 2, 4, 12, 14)]          # skips a piece (6-10)
    wanted += [(rows[1].id, f) for f in (10, 12, 22)]               # skips the first pieces
    serial = SerialImages()
    images = ParallelImages(make_engine(jobs=2), plan, ahead=2, piece_frames=3)
    try:
        for rid, f in wanted:
            assert images.get(rid, recs[rid], f) == serial.get(rid, recs[rid], f), (rid, f)
    finally:
        images.close()


def test_a_killed_worker_process_is_a_clear_error(video_workspace, tmp_path):
    import os
    import signal

    from ventura_viz.errors import VenturaError

    ws = video_workspace
    row = sorted(ws.store.recordings(), key=lambda r: r.name)[0]
    plan = [(row.id, str(ws.store.resolve_path(row.id)), ws.store.topics(row.id),
             list(range(row.frames)))]
    engine = make_engine(jobs=2)
    images = ParallelImages(engine, plan, ahead=1, piece_frames=4)
    rec = ws.open_recording(row.id)
    try:
        assert images.get(row.id, rec, 0) == SerialImages().get(row.id, rec, 0)
        for pid in list(engine._pool._processes):   # as the OOM killer would
            os.kill(pid, signal.SIGKILL)
        with pytest.raises(VenturaError, match="worker process re-encoding images died"):
            for f in range(4, row.frames):
                images.get(row.id, rec, f)
    finally:
        images.close(abort=True)


def test_jpeg_sources_are_copied_as_logged_with_workers(labelled_workspace, tmp_path):
    ws = labelled_workspace
    rows = sorted(ws.store.recordings(), key=lambda r: r.name)[:2]
    for r in rows:
        ws.store.set_review(r.id, 0, r.frames - 1, "accepted")
    opts = ExportOptions(recordings=tuple(r.name for r in rows))
    serial = export_dataset(ws, tmp_path / "serial", opts)
    two = export_dataset(ws, tmp_path / "jobs", opts, jobs=2)
    assert files_of(serial.path) == files_of(two.path)
    one = next(iter(sorted((two.path / "images").iterdir())))
    rec = ws.open_recording(rows[0].id)
    assert one.read_bytes() == bytes(rec.encoded(0).data)   # the logged JPEG itself


def test_cli_export_on_a_local_ray_cluster(video_workspace, tmp_path):
    pytest.importorskip("ray")
    ws = video_workspace
    ws.store.close()
    serial = tmp_path / "serial"
    run_cli("export", "-w", ws.root, "--out", serial, check=True)
    proc = run_cli("export", "-w", ws.root, "--out", tmp_path / "ray", "--ray", "--jobs", "2")
    assert proc.returncode == 0, proc.stderr
    assert "starting a local Ray cluster" in proc.stderr
    assert files_of(serial) == files_of(tmp_path / "ray")
    meta = json.loads((tmp_path / "ray" / "dataset.json").read_text())
    assert meta["samples"] == json.loads((serial / "dataset.json").read_text())["samples"]
    # formats that cannot use workers say so, and still export
    proc = run_cli("export", "-w", ws.root, "--out", tmp_path / "mcap", "--format", "mcap",
                   "--jobs", "2", check=True)
    assert "ran in this process" in proc.stdout
    # a mistyped address is one line, before anything starts
    for address, says in (("nohost", "--ray 'nohost'"), ("http://127.0.0.1:8265", "web address"),
                          ("127.0.0.1:99999", "not a port")):
        proc = run_cli("export", "-w", ws.root, "--out", tmp_path / "x", "--ray", address)
        assert proc.returncode == 2 and says in proc.stderr, (address, proc.stderr)
        assert "Traceback" not in proc.stderr and not (tmp_path / "x").exists()

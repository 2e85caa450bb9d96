"""kill -9 at random points of the jobs that write: the store is always whole afterwards."""

from __future__ import annotations

import multiprocessing as mp
import os
import random
import signal
import sqlite3
import time

import numpy as np
import pytest

from fault_helpers import kill_after, start_cli
from helpers import run_cli
from ventura_viz.store import Workspace
from ventura_viz.store.label_store import decode_changes


def _check_whole(root):
    conn = sqlite3.connect(root / "labels.sqlite")
    assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    conn.close()
    store = Workspace(root).store
    for row in store.recordings():
        table = store.mask_table(row.id)
        if store.has_track_set(row.id):  # done: every frame has its auto label and waypoints
            assert len(table["auto"]) == row.frames
            assert len(store.waypoint_frames(row.id)) == row.frames
            ts = store.latest_track_set(row.id)
            assert ts.crumbs.tracks.shape[0] == len(ts.crumbs.seed_frame) > 0
        else:  # not done: nothing half-made is visible
            assert not table["auto"] and not store.waypoint_frames(row.id)
    return store


@pytest.mark.parametrize("seed", [11])
def test_autolabel_killed_at_random_points(episodes_dir, tmp_path, seed):
    root = tmp_path / "ws"
    rng = random.Random(seed)
    for attempt in range(3):
        proc = start_cli("autolabel", episodes_dir, "-w", root, "--jobs", "2")
        kill_after(proc, rng.uniform(1.0, 5.0))
        _check_whole(root)
    run_cli("autolabel", episodes_dir, "-w", root, check=True)
    store = _check_whole(root)
    assert all(store.has_track_set(r.id) for r in store.recordings())


def _edit_forever(root: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    ws = Workspace(root, author="editor")
    rows = ws.store.recordings()
    while True:
        row = rows[int(rng.integers(len(rows)))]
        f = int(rng.integers(row.frames))
        kind = int(rng.integers(6))
        if kind == 0:
            m = np.zeros((row.height, row.width), bool)
            m[int(rng.integers(row.height // 2)):, : int(rng.integers(1, row.width))] = True
            ws.store.set_mask(row.id, f, m)
        elif kind == 1:
            x, y = rng.uniform(0, row.width), rng.uniform(0, row.height)
            ws.store.delete_crumbs_in_rect(row.id, f, (x - 30, y - 30, x + 30, y + 30))
        elif kind == 2:
            ws.store.set_review(row.id, f, min(f + 5, row.frames - 1), "accepted")
        elif kind == 3:
            ws.store.add_caption(row.id, f"edit at {f}", f, f)
        elif kind == 4:
            ws.store.undo(row.id)
        else:
            ws.store.redo(row.id)


@pytest.mark.parametrize("seed", [21, 22, 23])
def test_app_edits_killed_at_random_points(labelled_workspace, seed):
    ws = labelled_workspace
    root = ws.root
    shapes = {r.id: ws.store.latest_track_set(r.id).crumbs.tracks.shape
              for r in ws.store.recordings()}
    ws.store.close()
    rng = random.Random(seed)
    ctx = mp.get_context("spawn")
    p = ctx.Process(target=_edit_forever, args=(str(root), seed))
    p.start()
    time.sleep(rng.uniform(2.5, 6.0))
    os.kill(p.pid, signal.SIGKILL)
    p.join()
    store = _check_whole(root)
    for rid, shape in shapes.items():
        assert store.latest_track_set(rid).crumbs.tracks.shape == shape
    conn = sqlite3.connect(root / "labels.sqlite")
    entries = conn.execute("SELECT recording_id, action, changes, undone FROM history").fetchall()
    assert entries, "the editor made no edit before it was killed"
    for rid, action, changes, undone in entries:
        for table, key, before, after in decode_changes(changes):
            want = before if undone else after
            where = " AND ".join(f"{k} = ?" for k in key)
            row = conn.execute(f"SELECT * FROM {table} WHERE {where}",
                               tuple(key.values())).fetchone()
            if table in ("masks", "captions", "reviews") and want is None:
                continue  # a later edit may have written the row again
            if want is not None and table != "track_sets":
                assert row is not None, (action, table, key)
    # the store still takes edits and undoes them
    rid = store.recordings()[0].id
    store.add_caption(rid, "after the crash", 0, 0)
    assert store.undo(rid)["action"] == "add caption"

"""Label store: transactions, undo/redo, concurrency, crash safety, bad databases."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sqlite3
import threading

import numpy as np
import pytest

from ventura_viz.store import StoreError, Workspace
from ventura_viz.store.schema import SCHEMA_VERSION


@pytest.fixture
def ws(tmp_path, make_ros2_mcap):
    w = Workspace(tmp_path / "ws")
    w.rec = w.store.register_recording(make_ros2_mcap(n=30))
    return w


def square(h=64, w=96, y0=10, x0=10, s=20):
    m = np.zeros((h, w), bool)
    m[y0:y0 + s, x0:x0 + s] = True
    return m


def test_workspace_layout_and_wal(tmp_path):
    w = Workspace(tmp_path / "ws")
    for sub in ("exports", "rerun", "models"):
        assert (tmp_path / "ws" / sub).is_dir()
    conn = sqlite3.connect(tmp_path / "ws" / "labels.sqlite")
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert int(conn.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()[0]) \
        == SCHEMA_VERSION
    assert w.store.recordings() == []


def test_register_by_fingerprint_relinks_moved_file(ws, tmp_path):
    src = ws.rec.path
    moved = tmp_path / "moved.mcap"
    os.rename(src, moved)
    with pytest.raises(StoreError, match="no longer at"):
        ws.store.resolve_path(ws.rec.id)
    again = ws.store.register_recording(moved)
    assert again.id == ws.rec.id and again.path == str(moved.resolve())
    assert ws.store.resolve_path(ws.rec.id) == moved.resolve()
    assert len(ws.store.recordings()) == 1


def test_a_link_to_a_read_only_log_is_registered_as_the_link_with_its_sidecar(tmp_path,
                                                                               make_mp4):
    """Review: a video linked into a folder of one's own, with a sidecar beside the link, was
    registered by its target's path: without the sidecar (no intrinsics, no poses) and under
    the target's name, while `info` on the link used both."""
    import shutil

    from ventura_viz.io import open_recording

    clip = make_mp4("original.mp4", n=8)
    mine = tmp_path / "mine"
    mine.mkdir()
    shutil.move(str(clip.with_name(clip.name + ".json")), mine / "link.mp4.json")
    (mine / "link.mp4").symlink_to(clip)
    assert open_recording(mine / "link.mp4").has_poses
    w = Workspace(tmp_path / "ws_link")
    row = w.store.register_recording(mine / "link.mp4")
    assert row.name == "link.mp4" and row.has_poses and row.path == str(mine / "link.mp4")
    assert w.open_recording(row.id).intrinsics is not None
    assert w.store.find_recording(mine / "link.mp4").id == row.id


def test_mask_edit_undo_redo_scoped_to_recording(ws, make_ros2_mcap):
    s, rid = ws.store, ws.rec.id
    other = s.register_recording(make_ros2_mcap(name="other.mcap", n=12)).id
    s.put_masks(rid, "auto", {3: (square(), {"visible_crumbs": 9}, True)})
    s.set_mask(rid, 3, square(x0=40))
    s.set_mask(other, 1, square())
    mask, prov, _ = s.get_mask(rid, 3)
    assert prov == "edited" and mask[15, 45]
    assert s.undo(rid)["action"] == "edit mask"
    mask, prov, _ = s.get_mask(rid, 3)
    assert prov == "auto" and mask[15, 15] and not mask[15, 45]
    assert s.get_mask(other, 1)[1] == "edited"  # the other recording's edit is untouched
    assert s.redo(rid)["action"] == "edit mask"
    assert s.get_mask(rid, 3)[1] == "edited"
    assert s.undo(rid) and s.undo(rid) is None  # auto labels are not user edits
    s.set_mask(rid, 4, square())
    assert s.redo(rid) is None  # a new edit clears the redo stack


def test_captions_reviews_and_history(ws):
    s, rid = ws.store, ws.rec.id
    cid = s.add_caption(rid, "go to the cone", 0, 10, kind="seed", task_type="object_goal")
    s.edit_caption(cid, text="drive to the orange cone")
    cap = s.caption(cid)
    assert cap.text == "drive to the orange cone" and cap.kind == "human"
    s.delete_caption(cid)
    assert s.captions(rid, 5) == []
    assert s.undo(rid)["action"] == "delete caption" and s.captions(rid, 5)[0].text.startswith("drive")
    assert s.captions(rid, 20) == []
    s.set_review(rid, 0, 9, "accepted")
    s.set_review(rid, 5, 7, "rejected", note="tracks drift")
    st = s.review_status(rid)
    assert list(st[:11]) == ["accepted"] * 5 + ["rejected"] * 3 + ["accepted"] * 2 + \
        ["unreviewed"]
    assert s.review_notes(rid, 6) == ["tracks drift"]
    assert [h["action"] for h in s.history(rid)][:2] == ["mark rejected", "mark accepted"]
    with pytest.raises(StoreError, match="review status"):
        s.set_review(rid, 0, 1, "maybe")
    with pytest.raises(StoreError, match="empty"):
        s.add_caption(rid, "   ", 0, 1)


def test_a_new_caption_text_drops_the_variants_of_the_old_one(ws):
    """Variants cover their caption's frames; once the caption says something else they would
    be exported as paraphrases of the new text (review found "stay clear of the bench" beside
    "keep driving forward"). They go in the same edit, and come back with its undo."""
    s, rid = ws.store, ws.rec.id
    cid = s.add_caption(rid, "navigate to the person in red", 0, 50, kind="seed")
    v1 = s.add_caption(rid, "go to the person in red", 0, 50, kind="augmented")
    v2 = s.add_caption(rid, "head for the person in red", 0, 50, kind="augmented")
    other = s.add_caption(rid, "drive on", 60, 90, kind="augmented")    # another range
    assert s.edit_caption(cid, task_type="object_goal") == 0          # same text: kept
    assert s.edit_caption(cid, text="navigate to the person in red") == 0
    assert s.edit_caption(cid, text="go to the bench, then stop") == 2
    alive = {c.id for c in s.captions(rid)}
    assert alive == {cid, other} and v1 not in alive and v2 not in alive
    assert s.undo(rid)["action"] == "edit caption"
    assert {c.id for c in s.captions(rid)} == {cid, v1, v2, other}
    assert s.caption(cid).text == "navigate to the person in red"
    # editing a variant itself leaves its siblings alone
    assert s.edit_caption(v1, text="walk up to the person in red") == 0
    assert v2 in {c.id for c in s.captions(rid)}


def _edit_worker(db_root: str, rid: int, worker: int, n: int) -> None:
    w = Workspace(db_root)
    for i in range(n):
        w.store.add_caption(rid, f"worker {worker} edit {i}", i, i + 1)


def test_concurrent_threads_and_processes_lose_no_edit(ws):
    rid, n = ws.rec.id, 15
    threads = [threading.Thread(target=_edit_worker, args=(ws.root, rid, k, n)) for k in range(3)]
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_edit_worker, args=(str(ws.root), rid, 10 + k, n))
             for k in range(2)]
    for t in threads + procs:
        t.start()
    for t in threads + procs:
        t.join(timeout=120)
    assert all(p.exitcode == 0 for p in procs)
    texts = {c.text for c in ws.store.captions(rid)}
    assert len(texts) == 5 * n
    assert len(ws.store.history(rid, limit=1000)) == 5 * n


def _write_forever(db_root: str, rid: int) -> None:
    w = Workspace(db_root)
    i = 0
    while True:
        w.store.set_mask(rid, i % 30, square(x0=i % 60))
        w.store.add_caption(rid, f"edit {i}", 0, 1)
        i += 1


def test_killed_writer_leaves_database_consistent(ws):
    ctx = mp.get_context("spawn")
    p = ctx.Process(target=_write_forever, args=(str(ws.root), ws.rec.id))
    p.start()
    import time

    deadline = time.time() + 60
    while time.time() < deadline and len(ws.store.captions(ws.rec.id)) < 20:
        time.sleep(0.2)
    os.kill(p.pid, signal.SIGKILL)
    p.join()
    conn = sqlite3.connect(ws.root / "labels.sqlite")
    assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    caps = ws.store.captions(ws.rec.id)
    hist = ws.store.history(ws.rec.id, limit=100000)
    # every committed edit has both its row and its history entry
    assert len(hist) == len(caps) + len({h["id"] for h in hist if h["action"] == "edit mask"})
    assert len(caps) >= 20


def test_bad_databases_are_refused_untouched(tmp_path):
    root = tmp_path / "ws"
    Workspace(root).store.close()
    db = root / "labels.sqlite"
    # newer schema
    conn = sqlite3.connect(db)
    conn.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION + 5),))
    conn.commit()
    conn.close()
    before = db.read_bytes()
    with pytest.raises(StoreError, match="newer"):
        Workspace(root)
    assert db.read_bytes() == before
    # corrupt file
    db.write_bytes(b"this is not sqlite at all" * 10)
    for f in root.glob("labels.sqlite-*"):
        f.unlink()
    with pytest.raises(StoreError, match="not an SQLite"):
        Workspace(root)
    assert db.read_bytes() == b"this is not sqlite at all" * 10
    # missing database in an existing workspace
    db.unlink()
    with pytest.raises(StoreError, match="no labels.sqlite"):
        Workspace(root)
    assert not db.exists()


def test_workspace_paths_stay_inside(tmp_path):
    w = Workspace(tmp_path / "ws")
    assert w.inside("exports/a").parent == (tmp_path / "ws" / "exports").resolve()
    from ventura_viz.errors import VenturaError

    for bad in ("../escape", "/etc/passwd", "exports/../../x"):
        with pytest.raises(VenturaError, match="leaves the workspace"):
            w.inside(bad)


def test_workspace_cli_add_list_review(tmp_path, make_ros2_mcap):
    import json

    from helpers import run_cli

    rec = make_ros2_mcap(name="drive.mcap", n=20)
    ws = tmp_path / "ws"
    assert "drive.mcap: id 1, 20 frames" in run_cli("workspace", "add", rec, "-w", ws,
                                                 check=True).stdout
    out = run_cli("workspace", "review", "-w", ws, "drive.mcap", "--frames", "2:9", "--status",
                  "rejected", "--note", "blurry", check=True).stdout
    assert "frames 2..9 marked rejected" in out
    rows = json.loads(run_cli("workspace", "list", "-w", ws, "--json", check=True).stdout)
    assert rows[0]["name"] == "drive.mcap" and rows[0]["rejected"] == 8
    bad = run_cli("workspace", "review", "-w", ws, "drive.mcap", "--frames", "5:99")
    assert bad.returncode == 2 and "outside 0..19" in bad.stderr


def test_workspace_list_counts_failed_frames_still_to_fix(labelled_workspace):
    """A failed auto label fixed by hand no longer counts as one to fix (review: the list
    still said 36 failed after all 36 were fixed)."""
    import json

    from helpers import run_cli

    ws = labelled_workspace
    row = sorted(ws.store.recordings(), key=lambda r: r.name)[0]
    failed = sorted(f for f, v in ws.store.mask_table(row.id)["auto"].items()
                    if not v["success"])
    assert len(failed) >= 2
    mask = np.zeros((row.height, row.width), bool)
    mask[row.height // 2:, row.width // 3: 2 * row.width // 3] = True
    ws.store.set_mask(row.id, failed[0], mask)
    listed = {r["id"]: r for r in json.loads(run_cli("workspace", "list", "-w", ws.root,
                                                     "--json", check=True).stdout)}
    got = listed[row.id]
    assert got["auto_masks"] - got["auto_ok"] == len(failed)      # still failed auto labels
    assert got["failed_unfixed"] == len(failed) - 1 and got["edited_masks"] == 1
    text = run_cli("workspace", "list", "-w", ws.root, check=True).stdout
    assert "to fix" in text.splitlines()[0]


def _crumbs(n, horizon, seed0=0):
    from ventura_viz.labels.breadcrumbs import BandedTracks

    rng = np.random.default_rng(n + seed0)
    return BandedTracks(rng.random((n, horizon, 2), np.float32) * 50, rng.random((n, horizon)) > 0.3,
                        np.arange(seed0, seed0 + n, dtype=np.int32), (np.arange(n) % 2).astype(np.int8),
                        np.zeros(n, bool))


def test_chunked_track_set_is_invisible_until_finished(ws):
    store, rid = ws.store, ws.rec.id
    ts = store.begin_track_set(rid, "lk", {"a": 1})
    store.append_track_chunk(ts, 4, _crumbs(3, 5, seed0=4))  # arrives out of order
    store.append_track_chunk(ts, 0, _crumbs(4, 5))
    assert not store.has_track_set(rid) and store.latest_track_set(rid) is None
    store.finish_track_set(ts)
    got = store.latest_track_set(rid)
    assert store.has_track_set(rid) and got.params == {"a": 1}
    np.testing.assert_array_equal(got.crumbs.seed_frame, np.arange(7))
    np.testing.assert_allclose(got.crumbs.tracks[:4], _crumbs(4, 5).tracks)
    assert got.crumbs.disabled.shape == (7,)
    # an interrupted run's leftovers are dropped when the next run begins
    dangling = store.begin_track_set(rid, "lk", {})
    store.append_track_chunk(dangling, 0, _crumbs(2, 5))
    store.begin_track_set(rid, "lk", {})
    conn = sqlite3.connect(ws.root / "labels.sqlite")
    assert conn.execute("SELECT COUNT(*) FROM track_chunks WHERE track_set_id = ?",
                        (dangling,)).fetchone()[0] == 0
    conn.close()
    assert store.latest_track_set(rid).id == ts
    # ... and by drop_dead_runs, which a run that skips the recording calls (nothing staged
    # stays behind), leaving the finished set alone
    dangling = store.begin_track_set(rid, "lk", {})
    store.put_masks(rid, "auto", {0: (np.ones((4, 4), bool), {}, True)}, staged_for=dangling)
    assert store.interrupted_runs(rid) == 1 and store.drop_dead_runs(rid) == 1
    conn = sqlite3.connect(ws.root / "labels.sqlite")
    assert conn.execute("SELECT COUNT(*) FROM staged_masks").fetchone()[0] == 0
    conn.close()
    assert store.interrupted_runs(rid) == 0 and store.latest_track_set(rid).id == ts


def test_schema_v1_database_is_migrated_and_keeps_its_track_set(tmp_path, make_ros2_mcap):
    """A label store written by the first release (whole track set in one blob) opens, is
    migrated in place to the current schema, and its crumbs read back unchanged."""
    import io

    from ventura_viz.store.schema import MIGRATIONS

    root = tmp_path / "ws"
    w = Workspace(root)
    rid = w.store.register_recording(make_ros2_mcap(n=12)).id
    v1_columns = ("id, fingerprint, path, name, format, frames, duration_s, fps, width, height, "
                  "has_poses, info_json, added_at")
    rows = [tuple(r) for r in sqlite3.connect(root / "labels.sqlite").execute(
        f"SELECT {v1_columns} FROM recordings")]
    w.store.close()
    for f in root.glob("labels.sqlite*"):
        f.unlink()
    old = _crumbs(6, 4)
    buf = io.BytesIO()
    np.savez_compressed(buf, tracks=old.tracks, visibility=old.visibility,
                        seed_frame=old.seed_frame, side=old.side)
    conn = sqlite3.connect(root / "labels.sqlite")
    conn.executescript(MIGRATIONS[1])
    conn.execute("INSERT INTO meta VALUES('schema_version', '1')")
    conn.executemany(f"INSERT INTO recordings VALUES ({','.join('?' * len(rows[0]))})", rows)
    conn.execute("INSERT INTO track_sets(recording_id, tracker, params_json, data, created_at) "
                 "VALUES (?, 'lk', '{}', ?, 0)", (rid, buf.getvalue()))
    conn.commit()
    conn.close()
    store = Workspace(root).store
    got = store.latest_track_set(rid)
    np.testing.assert_allclose(got.crumbs.tracks, old.tracks)
    np.testing.assert_array_equal(got.crumbs.visibility, old.visibility)
    version = sqlite3.connect(root / "labels.sqlite").execute(
        "SELECT value FROM meta WHERE key = 'schema_version'").fetchone()[0]
    assert int(version) == SCHEMA_VERSION == 3

"""The label store under damage: empty, corrupt, full, hostile, shared by two writers."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import sqlite3
import threading
from pathlib import Path

import numpy as np
import pytest

from fault_helpers import assert_one_error
from helpers import run_cli
from ventura_viz.store import StoreError, Workspace


def _labelled_copy(labelled_workspace):
    ws = labelled_workspace
    row = sorted(ws.store.recordings(), key=lambda r: r.name)[0]
    ws.store.set_review(row.id, 0, 10, "accepted")
    ws.store.add_caption(row.id, "go left of the bench", 0, 10)
    ws.store.close()
    return ws.root, row


def test_zero_byte_store_is_refused_not_recreated(labelled_workspace, episodes_dir):
    root, row = _labelled_copy(labelled_workspace)
    run_cli("workspace", "backup", "-w", root, check=True)
    db = root / "labels.sqlite"
    db.write_bytes(b"")
    for f in root.glob("labels.sqlite-*"):
        f.unlink()
    for args in (("workspace", "list"), ("export", "--out", root.parent / "x"),
                 ("autolabel", episodes_dir), ("app", "--no-autolabel", "--port", "0")):
        assert_one_error(run_cli(*args[:1], *args[1:], "-w", root), "empty (0 bytes)")
        assert db.stat().st_size == 0  # never silently re-created
    out = json.loads(run_cli("workspace", "recover", "-w", root, "--from-backup", "--json",
                             check=True).stdout)
    assert out["check"]["ok"] and out["method"].startswith("backup")
    store = Workspace(root).store
    assert any(c.text == "go left of the bench" for c in store.captions(row.id))


def _damage(db, fraction=0.6, pages=3):
    """Overwrite a few pages in the body of the file (not the header)."""
    size = db.stat().st_size
    page = 4096
    with open(db, "r+b") as f:
        for k in range(pages):
            f.seek((int(size * fraction) // page + 2 * k) * page)
            f.write(os.urandom(page // 2) + b"\xff" * (page // 2))


@pytest.mark.parametrize("method", ["salvage", "auto"])
def test_corrupt_store_is_refused_then_recovered(labelled_workspace, episodes_dir, method):
    """`auto` tries SQLite's .recover (the sqlite3 shell; Debian 12's 3.40 fails on this
    damage with "SQL logic error") and falls back to salvaging rows."""
    root, row = _labelled_copy(labelled_workspace)
    db = root / "labels.sqlite"
    conn = sqlite3.connect(db)
    conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    rows_before = conn.execute("SELECT COUNT(*) FROM masks").fetchone()[0]
    conn.close()
    _damage(db)
    damaged = db.read_bytes()
    for args in (("workspace", "list"), ("workspace", "review", row.name, "--frames", "0:3"),
                 ("export", "--out", root.parent / "x"), ("autolabel", episodes_dir)):
        assert_one_error(run_cli(*args, "-w", root), "damaged", "workspace recover")
        assert db.read_bytes() == damaged  # nothing was written into the damaged file
    check = run_cli("workspace", "check", "-w", root)
    assert check.returncode == 1 and "DAMAGED" in check.stdout
    out = json.loads(run_cli("workspace", "recover", "-w", root, "--method", method, "--json",
                             check=True).stdout)
    assert out["check"]["ok"], out
    assert out["method"].startswith("sqlite .recover" if method == "sqlite" else
                                    ("salvage", "sqlite .recover"))
    assert os.path.exists(out["kept_damaged_file"])
    assert open(out["kept_damaged_file"], "rb").read() == damaged
    store = Workspace(root).store
    assert store.recordings()  # the recordings survived
    got = sqlite3.connect(db).execute("SELECT COUNT(*) FROM masks").fetchone()[0]
    assert 0 < got <= rows_before
    json.loads(run_cli("workspace", "list", "-w", root, "--json", check=True).stdout)


def test_full_disk_is_reported_and_leaves_the_store_whole(small_disk, episodes_dir, tmp_path):
    disk = small_disk(2.5)
    root = disk / "ws"
    paths = sorted(episodes_dir.glob("*.mcap"))
    run_cli("autolabel", paths[0], "-w", root, check=True)  # fits
    conn = sqlite3.connect(root / "labels.sqlite")
    first = conn.execute("SELECT COUNT(*) FROM masks").fetchone()[0]
    conn.close()
    filler = disk / "filler.bin"
    free = shutil.disk_usage(disk).free
    filler.write_bytes(b"\0" * max(0, free - 300_000))
    proc = run_cli("autolabel", *paths[1:], "-w", root)
    assert_one_error(proc, "disk is full")
    conn = sqlite3.connect(root / "labels.sqlite")
    assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    assert conn.execute("SELECT COUNT(*) FROM masks").fetchone()[0] == first
    conn.close()
    filler.unlink()
    ws = Workspace(root)
    rid = ws.store.recordings()[0].id
    ws.store.set_review(rid, 0, 40, "accepted")
    ws.store.close()
    ds_disk = small_disk(0.3)
    proc = run_cli("export", "-w", root, "--out", ds_disk / "ds")
    assert_one_error(proc, "no space left")
    assert os.listdir(ds_disk) == []  # nothing half-written was kept


class _Payload:
    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        return (os.system, (f"touch {self.target}",))


def test_undo_history_from_a_crafted_store_runs_no_code(tmp_path, make_ros2_mcap):
    from ventura_viz.store.schema import MIGRATIONS

    root = tmp_path / "ws"
    w = Workspace(root)
    rid = w.store.register_recording(make_ros2_mcap(n=12)).id
    w.store.close()
    # a schema-2 store with a pickled history entry that would run a command when unpickled
    conn = sqlite3.connect(root / "labels.sqlite")
    rows = conn.execute("SELECT id, fingerprint, path, name, format, frames, duration_s, fps, "
                        "width, height, has_poses, info_json, added_at FROM recordings").fetchall()
    conn.close()
    for f in root.glob("labels.sqlite*"):
        f.unlink()
    conn = sqlite3.connect(root / "labels.sqlite")
    for v in (1, 2):
        conn.executescript(MIGRATIONS[v])
    conn.execute("INSERT INTO meta VALUES('schema_version', '2')")
    conn.executemany(f"INSERT INTO recordings VALUES ({','.join('?' * 13)})", rows)
    marker = tmp_path / "pwned"
    evil = pickle.dumps([("captions", {"id": 1}, None, _Payload(marker))])
    plain = pickle.dumps([("captions", {"id": 7}, None,
                           {"id": 7, "recording_id": rid, "frame_start": 0, "frame_end": 3,
                            "text": "kept", "kind": "human", "task_type": None, "author": "a",
                            "created_at": 0.0, "edited_at": 0.0, "deleted": 0})])
    conn.executemany("INSERT INTO history(recording_id, action, changes, author, created_at) "
                     "VALUES (?, ?, ?, 'x', 0)", [(rid, "evil", evil), (rid, "add caption",
                                                                         plain)])
    conn.commit()
    conn.close()
    store = Workspace(root).store  # migrates: pickles become JSON, unsafe ones are dropped
    assert not marker.exists()
    assert [h["action"] for h in store.history(rid)] == ["add caption"]
    assert store.undo(rid)["action"] == "add caption"
    assert store.redo(rid)["action"] == "add caption"
    assert [c.text for c in store.captions(rid)] == ["kept"]
    assert not marker.exists()
    # a JSON entry naming another table or a column that is not a name is refused
    for changes in ([["sqlite_master", {"name": "x"}, None, None]],
                    [["captions", {"id = 1 OR 1": 1}, None, None]]):
        with store.transaction() as c:
            c.execute("INSERT INTO history(recording_id, action, changes, author, created_at) "
                      "VALUES (?, 'crafted', ?, 'x', 0)", (rid, json.dumps(changes).encode()))
        with pytest.raises(StoreError, match="undo entry"):
            store.undo(rid)
        with store.transaction() as c:
            c.execute("DELETE FROM history WHERE action = 'crafted'")


def test_gnm_pickle_cannot_run_code(gnm_folder, tmp_path):
    marker = tmp_path / "pwned_gnm"
    (gnm_folder / "traj_data.pkl").write_bytes(pickle.dumps({"position": _Payload(marker),
                                                             "yaw": [0.0]}))
    assert_one_error(run_cli("info", gnm_folder), "traj_data.pkl", "refusing to load")
    assert not marker.exists()


def test_two_writers_and_tabs_see_every_commit(labelled_workspace):
    """Two writers at once lose nothing; a second connection (a tab's watcher) sees each of
    two consecutive undos as a change (it compared only the newest history entry before)."""
    ws = labelled_workspace
    row = sorted(ws.store.recordings(), key=lambda r: r.name)[0]
    watcher = Workspace(ws.root).store
    seen = watcher.data_version()
    errors = []

    def writer(k):
        try:
            w = Workspace(ws.root)
            for i in range(20):
                w.store.add_caption(row.id, f"writer {k} caption {i}", i, i + 1)
                w.store.set_review(row.id, i, i, "accepted" if k else "rejected")
        except Exception as exc:  # reported below
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not errors
    assert len({c.text for c in ws.store.captions(row.id)}) >= 40
    assert watcher.data_version() != seen
    for _ in range(2):
        before = watcher.data_version()
        assert ws.store.undo(row.id) is not None
        assert watcher.data_version() != before  # each undo is seen
    assert np.sum(ws.store.review_status(row.id) != "unreviewed") >= 19


def test_check_and_recover_leave_nothing_behind(labelled_workspace):
    root, _row = _labelled_copy(labelled_workspace)
    db = root / "labels.sqlite"
    conn = sqlite3.connect(db)
    conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    conn.close()
    for side in ("-wal", "-shm"):
        Path(f"{db}{side}").unlink(missing_ok=True)
    before = sorted(p.name for p in root.iterdir())
    assert run_cli("workspace", "check", "-w", root).returncode == 0
    assert sorted(p.name for p in root.iterdir()) == before   # "writes nothing"
    healthy = run_cli("workspace", "recover", "-w", root)
    assert_one_error(healthy, "healthy")
    assert sorted(p.name for p in root.iterdir()) == before
    # what a killed recover left is removed by the next one
    stale = root / f".labels.sqlite.recovering-{2 ** 22 + 17}"
    stale.write_bytes(b"half a database")
    assert_one_error(run_cli("workspace", "recover", "-w", root, "--empty"), "healthy",
                     "--force")
    run_cli("workspace", "recover", "-w", root, "--empty", "--force", check=True)
    assert not stale.exists()
    assert list(root.glob("labels.sqlite.replaced-*")), "the healthy file is kept, named so"
    # nothing of the temp database stays, its lock file included (review)
    assert not [p.name for p in root.iterdir() if "recovering" in p.name]


def test_recover_refuses_a_store_in_use_and_empty_salvage(labelled_workspace):
    root, _row = _labelled_copy(labelled_workspace)
    run_cli("workspace", "backup", "-w", root, check=True)
    app_like = Workspace(root)          # an app or a job with the store open
    try:
        for flags in (("--from-backup", "--force"), ("--empty", "--force")):
            assert_one_error(run_cli("workspace", "recover", "-w", root, *flags),
                             "open in another process", "stop it first")
        # a healthy store is not rolled back to a backup without --force
    finally:
        app_like.store.close()
    assert_one_error(run_cli("workspace", "recover", "-w", root, "--from-backup"), "healthy")
    # a store damaged beyond salvage: an error that points at the backup, nothing replaced
    db = root / "labels.sqlite"
    for side in ("-wal", "-shm"):
        Path(f"{db}{side}").unlink(missing_ok=True)
    with open(db, "r+b") as f:
        f.write(b"\0" * 100)           # the header and the first page's start: nothing readable
    before = db.read_bytes()
    out = run_cli("workspace", "recover", "-w", root)
    if out.returncode != 0:
        assert_one_error(out, "nothing could be salvaged", "--from-backup")
        assert db.read_bytes() == before
    run_cli("workspace", "recover", "-w", root, "--from-backup", check=True)
    assert run_cli("workspace", "check", "-w", root).returncode == 0


def test_check_counts_what_the_write_ahead_log_holds(labelled_workspace):
    """After a kill -9 the newest rows can sit in labels.sqlite-wal: check says so, rather
    than giving the main file's size as if it were all."""
    root, _row = _labelled_copy(labelled_workspace)
    conn = sqlite3.connect(root / "labels.sqlite")
    try:
        conn.execute("PRAGMA wal_autocheckpoint=0")
        conn.execute("UPDATE recordings SET name = name || ' (renamed)'")   # a copy
        conn.commit()   # in the log, not yet in the main file, while this connection lives
        out = run_cli("workspace", "check", "-w", root)
        assert out.returncode == 0 and "in its write-ahead log" in out.stdout, out.stdout
    finally:
        conn.close()


def test_zero_byte_check_advises_what_works(labelled_workspace):
    root, _row = _labelled_copy(labelled_workspace)
    (root / "labels.sqlite").write_bytes(b"")
    for f in root.glob("labels.sqlite-*"):
        f.unlink()
    check = run_cli("workspace", "check", "-w", root)
    assert check.returncode == 1 and "--from-backup" in check.stdout and "--empty" in check.stdout

"""The label store: one SQLite database per workspace, safe for threads and processes.

Every user edit is one `BEGIN IMMEDIATE` transaction that also appends an undo entry (the rows
it changed, before and after, as JSON data), so undo/redo are per recording and edits are
durable when the call returns (WAL, synchronous=FULL). Bulk writes of the auto-labeller are
transactions too, but not undo entries: they are not a person's edit. A run of the labeller
writes beside the labels it replaces (staged under its track set) and switches over in one
transaction when it finishes, so an interrupted run, even a relabel, loses nothing.

Damage is never written into: the database is checked when opened (`PRAGMA quick_check`), and
a store that reports damage later refuses further writes. SQLite's own errors (disk full,
damage, a read-only file) become one-line `StoreError`s that say what to do.
"""

from __future__ import annotations

import contextlib
import hashlib
import base64
import io
import json
import os
import re
import socket
import sqlite3
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator, Sequence

import cv2
import numpy as np

from ventura_viz.errors import VenturaError
from ventura_viz.procs import pid_alive
from ventura_viz.store.schema import MIGRATIONS, SCHEMA_VERSION
from ventura_viz.vocab import (
    CAPTION_KINDS,
    LABEL_PRIORITY,
    PROVENANCES,
    REVIEW_STATUSES,
    STAGED_PROVENANCES,
)

if TYPE_CHECKING:
    from ventura_viz.labels.breadcrumbs import BandedTracks


# Primary keys of the tables that history entries touch.
KEYS = {"masks": ("recording_id", "frame", "provenance"), "captions": ("id",),
        "reviews": ("id",), "track_sets": ("id",)}
RECOVER_HINT = ("check it with `ventura-viz workspace check`, then `ventura-viz workspace "
                "recover` (salvages every readable row into a new database, keeping the damaged "
                "file beside it)")


class StoreError(VenturaError):
    """The label store cannot be opened or an edit is invalid."""


@dataclass(frozen=True)
class RecordingRow:
    id: int
    fingerprint: str
    path: str
    name: str
    format: str
    frames: int
    duration_s: float
    fps: float
    width: int
    height: int
    has_poses: bool
    info: dict
    camera: str = ""
    topics: dict = field(default_factory=dict)
    geometry: dict = field(default_factory=dict)

    @property
    def file_stem(self) -> str:
        """A file-name-safe stem for what is written about this recording (exports, .rrd)."""
        return file_stem(self.name)


def file_stem(recording_name: str) -> str:
    """`drive.mcap` -> `drive`; `drive.mcap [/rear/image]` -> `drive_rear_image`."""
    base, _, camera = recording_name.partition(" [")
    stem = Path(base).stem + ("_" + camera.rstrip("]").strip("/") if camera else "")
    return re.sub(r"[^\w.-]+", "_", stem).strip("_") or "recording"


@dataclass
class TrackSet:
    """A stored run of the breadcrumb tracker: which tracker, its parameters, and the crumbs
    (`ventura_viz.labels.breadcrumbs.BandedTracks`, with `disabled` as a person left it)."""

    id: int
    tracker: str
    params: dict
    crumbs: "BandedTracks"


@dataclass(frozen=True)
class Caption:
    id: int
    recording_id: int
    frame_start: int
    frame_end: int
    text: str
    kind: str
    task_type: str | None
    author: str
    created_at: float
    edited_at: float
    deleted: bool


def fingerprint_path(path: Path) -> str:
    """Content fingerprint: size plus the first and last MiB (a folder: its file listing)."""
    h = hashlib.sha256()
    if path.is_dir():
        for p in sorted(path.rglob("*")):
            if p.is_file():
                h.update(f"{p.relative_to(path)}:{p.stat().st_size};".encode())
        return "dir-" + h.hexdigest()[:32]
    size = path.stat().st_size
    h.update(str(size).encode())
    with open(path, "rb") as f:
        h.update(f.read(1 << 20))
        if size > 2 << 20:
            f.seek(-(1 << 20), 2)
            h.update(f.read())
    return h.hexdigest()[:32]


def encode_mask(mask: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", (np.asarray(mask) > 0).astype(np.uint8) * 255)
    if not ok:
        raise StoreError("mask PNG encoding failed")
    return buf.tobytes()


def decode_mask(data: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE) > 127


class StoredMask:
    """A mask as the store holds it (the PNG `encode_mask` wrote), decoded only when asked:
    an export copies the PNG, and only a filter or a format that needs pixels decodes it."""

    __slots__ = ("png", "_array")

    def __init__(self, png: bytes):
        self.png = png
        self._array: np.ndarray | None = None

    @property
    def array(self) -> np.ndarray:
        """bool H x W."""
        if self._array is None:
            self._array = decode_mask(self.png)
        return self._array


def encode_track_chunk(crumbs) -> bytes:
    """A BandedTracks slice as stored in `track_chunks` (`append_track_chunk` takes either)."""
    return _npz(tracks=crumbs.tracks.astype(np.float32), visibility=crumbs.visibility,
                seed_frame=crumbs.seed_frame.astype(np.int32),
                side=crumbs.side.astype(np.int8), disabled=crumbs.disabled.astype(bool))


def _mask_png(mask) -> bytes:
    """A mask for the store: a boolean image, or one already PNG-encoded by `encode_mask`
    (auto-labelling workers encode their masks themselves)."""
    return mask if isinstance(mask, bytes) else encode_mask(mask)


def _npz(**arrays: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


class LabelStore:
    """Open (or create) the label database at `db_path`.

    Raises:
        StoreError: the file is missing (and `create` is False), empty although its workspace
            says it holds labels, not a database, damaged, or from a newer release.
    """

    def __init__(self, db_path: str | Path, *, create: bool = False, author: str = "user",
                 expect_labels: bool = False):
        self.path = Path(db_path)
        self.author = author
        self.damaged: str | None = None
        self._local = threading.local()
        self._all_conns: list[sqlite3.Connection] = []
        self._conns_lock = threading.Lock()
        # Never open() the database file ourselves: closing any descriptor of it drops this
        # process's POSIX locks, which silently corrupts SQLite in other threads. stat() is safe.
        if not self.path.exists() and not create:
            raise StoreError("label database is missing (expected labels.sqlite)", self.path)
        if expect_labels and self.path.exists() and self.path.stat().st_size == 0:
            raise StoreError("label database is empty (0 bytes) although the workspace has one: "
                             "its labels were lost (a crash, a full disk or a copy cut short?). "
                             "Nothing was written. Restore a backup with `ventura-viz workspace "
                             "recover --from-backup`, or start afresh with `ventura-viz "
                             "workspace recover --empty`", self.path)
        self._inuse = _hold_in_use(self.path)
        self._migrate()
        self._quick_check()

    # -- connections ---------------------------------------------------------------------------
    def _conn(self) -> sqlite3.Connection:
        conn = getattr(self._local, "conn", None)
        if conn is None:
            try:
                conn = sqlite3.connect(self.path, timeout=30.0, isolation_level=None,
                                       check_same_thread=False)
                conn.row_factory = sqlite3.Row
                conn.execute("PRAGMA foreign_keys = ON")
                conn.execute("PRAGMA busy_timeout = 30000")
                if conn.execute("PRAGMA journal_mode").fetchone()[0] != "wal":
                    conn.execute("PRAGMA journal_mode = WAL")
                conn.execute("PRAGMA synchronous = FULL")
            except sqlite3.DatabaseError as exc:
                raise self._error(exc, "cannot open label database") from exc
            self._local.conn = conn
            with self._conns_lock:
                self._all_conns.append(conn)
        return conn

    def _error(self, exc: sqlite3.Error, doing: str = "label store") -> StoreError:
        """SQLite's error as one line that says what happened and what to do."""
        text = " ".join(str(exc).split())
        low = text.lower()
        if "full" in low:
            return StoreError(f"{doing}: the disk is full; this change was not written and the "
                              "labels are as they were (free space, then retry)", self.path)
        if "not a database" in low:
            self.damaged = text
            return StoreError("not an SQLite database (corrupt label store?); it was left "
                              f"untouched ({text}): {RECOVER_HINT}", self.path)
        if "malformed" in low or "corrupt" in low:
            self.damaged = text
            return StoreError(f"{doing}: the label database is damaged ({text}); nothing more "
                              f"will be written to it: {RECOVER_HINT}", self.path)
        if "readonly" in low or "read-only" in low:
            return StoreError(f"{doing}: the label database is read-only ({text})", self.path)
        if "locked" in low or "busy" in low:
            return StoreError(f"{doing}: the label database stayed locked by another program "
                              f"for 30 s ({text}); retry when it is done", self.path)
        if "disk i/o" in low:
            return StoreError(f"{doing}: the disk reported an I/O error ({text}); this change "
                              "was not written", self.path)
        return StoreError(f"{doing}: {text}", self.path)

    @contextlib.contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """One atomic unit: BEGIN IMMEDIATE takes the write lock up front, so concurrent
        read-modify-write edits serialise instead of overwriting each other. SQLite's errors
        leave as StoreError, after the rollback."""
        if self.damaged:
            raise StoreError(f"the label database is damaged ({self.damaged}); nothing more "
                             f"will be written to it: {RECOVER_HINT}", self.path)
        conn = self._conn()
        if conn.in_transaction:  # nested use joins the outer transaction
            yield conn
            return
        try:
            conn.execute("BEGIN IMMEDIATE")
        except sqlite3.Error as exc:
            raise self._error(exc) from exc
        try:
            yield conn
        except BaseException as exc:
            with contextlib.suppress(sqlite3.Error):
                conn.execute("ROLLBACK")
            if isinstance(exc, sqlite3.Error):
                raise self._error(exc) from exc
            raise
        else:
            try:
                conn.execute("COMMIT")
            except sqlite3.Error as exc:
                with contextlib.suppress(sqlite3.Error):
                    conn.execute("ROLLBACK")
                raise self._error(exc) from exc

    def read(self, sql: str, args: Sequence = ()) -> list[sqlite3.Row]:
        """A query outside a transaction, its errors as StoreError."""
        try:
            return self._conn().execute(sql, tuple(args)).fetchall()
        except sqlite3.Error as exc:
            raise self._error(exc) from exc

    def data_version(self) -> int:
        """Changes whenever another connection (thread or process) commits: tabs poll it to
        stay in step with the store without decoding anything."""
        try:
            return int(self._conn().execute("PRAGMA data_version").fetchone()[0])
        except sqlite3.Error as exc:
            raise self._error(exc) from exc

    def close(self) -> None:
        """Close every connection this store opened, in any thread."""
        with self._conns_lock:
            conns, self._all_conns = self._all_conns, []
        for conn in conns:
            with contextlib.suppress(sqlite3.Error):
                conn.close()
        self._local = threading.local()
        inuse, self._inuse = getattr(self, "_inuse", None), None
        if inuse is not None:
            with contextlib.suppress(OSError):
                os.close(inuse)

    def _quick_check(self) -> None:
        try:
            rows = self._conn().execute("PRAGMA quick_check(5)").fetchall()
        except sqlite3.DatabaseError as exc:
            self.close()
            raise self._error(exc, "label database check") from exc
        problems = [" ".join(str(r[0]).split()) for r in rows if r[0] != "ok"]
        if problems:
            self.damaged = "; ".join(problems)[:300]
            self.close()
            raise StoreError(f"the label database is damaged (quick_check: {self.damaged}); "
                             f"nothing was written to it: {RECOVER_HINT}", self.path)

    def _migrate(self) -> None:
        try:
            conn = self._conn()
            has_meta = conn.execute(
                "SELECT name FROM sqlite_master WHERE type='table' AND name='meta'").fetchone()
            version = 0
            if has_meta:
                row = conn.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
                version = int(row[0]) if row else 0
        except StoreError:
            self.close()
            raise
        except sqlite3.DatabaseError as exc:  # a full disk, damage, not a database at all
            self.close()
            raise self._error(exc, "cannot open label database") from exc
        if version > SCHEMA_VERSION:
            self.close()
            raise StoreError(f"label database has schema version {version}, newer than this "
                             f"ventura-viz understands ({SCHEMA_VERSION}); upgrade ventura-viz",
                             self.path)
        if version == SCHEMA_VERSION:
            return
        # Rebuilding a table others reference needs foreign keys off (a DROP would cascade);
        # the pragma only takes effect outside a transaction.
        conn.execute("PRAGMA foreign_keys = OFF")
        try:
            for v in range(version + 1, SCHEMA_VERSION + 1):
                with self.transaction() as c:
                    for statement in _statements(MIGRATIONS[v]):
                        c.execute(statement)
                    if v in POST_MIGRATIONS:
                        POST_MIGRATIONS[v](c)
                    broken = c.execute("PRAGMA foreign_key_check").fetchall()
                    if broken:
                        raise StoreError(f"migration to schema {v} left {len(broken)} dangling "
                                         "references; nothing was changed", self.path)
                    c.execute("INSERT INTO meta(key, value) VALUES('schema_version', ?) "
                              "ON CONFLICT(key) DO UPDATE SET value = excluded.value", (str(v),))
        finally:
            conn.execute("PRAGMA foreign_keys = ON")

    # -- history machinery ---------------------------------------------------------------------
    def _row(self, conn, table: str, key: dict) -> dict | None:
        where = " AND ".join(f"{k} = ?" for k in key)
        r = conn.execute(f"SELECT * FROM {table} WHERE {where}", tuple(key.values())).fetchone()
        return dict(r) if r is not None else None

    def _put_row(self, conn, table: str, key: dict, row: dict | None) -> None:
        """Make the row at `key` be `row` (None: absent). An existing row is updated in place,
        never deleted and re-inserted: with foreign keys on, a delete would cascade to every
        row that references it (a track set's crumb chunks)."""
        if row is None:
            where = " AND ".join(f"{k} = ?" for k in key)
            conn.execute(f"DELETE FROM {table} WHERE {where}", tuple(key.values()))
            return
        cols = ", ".join(row)
        marks = ", ".join("?" for _ in row)
        keys = KEYS[table]
        updates = ", ".join(f"{c} = excluded.{c}" for c in row if c not in keys)
        conflict = (f"DO UPDATE SET {updates}" if updates else "DO NOTHING")
        conn.execute(f"INSERT INTO {table} ({cols}) VALUES ({marks}) "
                     f"ON CONFLICT({', '.join(keys)}) {conflict}", tuple(row.values()))

    @contextlib.contextmanager
    def _edit(self, recording_id: int, action: str) -> Iterator["_EditRecorder"]:
        """A user edit: one transaction, one history entry, the redo stack cleared."""
        with self.transaction() as conn:
            rec = _EditRecorder(self, conn)
            yield rec
            if rec.changes:
                conn.execute("DELETE FROM history WHERE recording_id = ? AND undone = 1",
                             (recording_id,))
                conn.execute("INSERT INTO history(recording_id, action, changes, author, "
                             "created_at) VALUES (?, ?, ?, ?, ?)",
                             (recording_id, action, encode_changes(rec.changes), self.author,
                              time.time()))

    def undo(self, recording_id: int) -> dict | None:
        """Undo the latest edit of this recording. Returns {action, frames, tables} of what
        was undone, or None when there is nothing to undo."""
        with self.transaction() as conn:
            row = conn.execute("SELECT id, action, changes FROM history WHERE recording_id = ? "
                               "AND undone = 0 ORDER BY id DESC LIMIT 1",
                               (recording_id,)).fetchone()
            if row is None:
                return None
            changes = decode_changes(row["changes"])
            for table, key, before, _after in reversed(changes):
                self._put_row(conn, table, key, before)
            conn.execute("UPDATE history SET undone = 1 WHERE id = ?", (row["id"],))
            return _touched(row["action"], changes)

    def redo(self, recording_id: int) -> dict | None:
        """Redo the earliest undone edit; returns what it touched (see `undo`), or None."""
        with self.transaction() as conn:
            row = conn.execute("SELECT id, action, changes FROM history WHERE recording_id = ? "
                               "AND undone = 1 ORDER BY id ASC LIMIT 1",
                               (recording_id,)).fetchone()
            if row is None:
                return None
            changes = decode_changes(row["changes"])
            for table, key, _before, after in changes:
                self._put_row(conn, table, key, after)
            conn.execute("UPDATE history SET undone = 0 WHERE id = ?", (row["id"],))
            return _touched(row["action"], changes)

    def history(self, recording_id: int, limit: int = 50) -> list[dict]:
        rows = self.read("SELECT id, action, author, created_at, undone FROM history WHERE "
                         "recording_id = ? ORDER BY id DESC LIMIT ?", (recording_id, limit))
        return [dict(r) for r in rows]

    # -- recordings ----------------------------------------------------------------------------
    def register_recording(self, path: str | Path, recording=None, *,
                           topics: dict | None = None) -> RecordingRow:
        """Add a recording, or find it by content (relinking a moved file to `path`).

        A recording is a file and the camera chosen in it. `topics` (`image_topic`,
        `pose_topic`, `camera_info_topic`, as chosen on the command line) are stored with it and
        used whenever the workspace opens it; another image topic of the same file is another
        recording (the second camera of a two-camera log). `recording`, when given, must have
        been opened with these topics."""
        from ventura_viz.io import open_recording
        from ventura_viz.io.summary import summarise

        # Absolute, but through symlinks as given: a link to a read-only log, with a sidecar
        # beside the link, is opened the way `info` opens it (sidecar, name) (review).
        path = Path(os.path.abspath(path))
        try:
            str(path).encode("utf-8")
        except UnicodeEncodeError:
            raise StoreError("the file name is not valid UTF-8; rename it to add it to a "
                             "workspace (names are stored as text)", path) from None
        topics = {k: v for k, v in (topics or {}).items() if v}
        camera = topics.get("image_topic", "")
        fp = fingerprint_path(path)
        with self.transaction() as conn:
            row = _same_recording(conn.execute("SELECT * FROM recordings WHERE fingerprint = ?",
                                               (fp,)).fetchall(), camera)
            if row is not None:
                stored = json.loads(row["topics_json"])
                if row["path"] != str(path) or {**stored, **topics} != stored:
                    conn.execute("UPDATE recordings SET path = ?, topics_json = ? WHERE id = ?",
                                 (str(path), json.dumps({**stored, **topics}), row["id"]))
                return self.recording(row["id"])
        rec = recording if recording is not None else open_recording(path, **topics)
        info = summarise(rec)
        info.pop("topics", None)
        with self.transaction() as conn:
            row = _same_recording(conn.execute("SELECT * FROM recordings WHERE fingerprint = ?",
                                               (fp,)).fetchall(), camera)
            taken = {r[0] for r in conn.execute("SELECT name FROM recordings")}
            name = _unique_name(path, camera, taken)
            if row is None:  # another process may have registered it meanwhile
                cur = conn.execute(
                    "INSERT INTO recordings(fingerprint, camera, path, name, format, frames, "
                    "duration_s, fps, width, height, has_poses, info_json, topics_json, "
                    "added_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (fp, camera, str(path), name, rec.format, len(rec), rec.duration_s, rec.fps,
                     info["width"], info["height"], int(rec.has_poses), json.dumps(info),
                     json.dumps(topics), time.time()))
                return self.recording(int(cur.lastrowid))
        return self.recording(row["id"])

    def set_geometry(self, recording_id: int, geometry: dict) -> None:
        """Remember a recording's robot geometry (`RobotGeometry.to_dict()`: values, sources,
        uncertainties); the auto-labeller writes what it resolved, the app writes edits."""
        self.recording(recording_id)
        with self.transaction() as conn:
            conn.execute("UPDATE recordings SET geometry_json = ? WHERE id = ?",
                         (json.dumps(geometry), recording_id))

    def geometry(self, recording_id: int) -> dict:
        """The stored robot geometry of a recording ({} before it was first resolved)."""
        return dict(self.recording(recording_id).geometry)

    def topics(self, recording_id: int) -> dict:
        """The topics chosen for a recording (only those that were chosen)."""
        return dict(self.recording(recording_id).topics)

    def _recording_row(self, r: sqlite3.Row) -> RecordingRow:
        return RecordingRow(id=r["id"], fingerprint=r["fingerprint"], path=r["path"],
                            name=r["name"], format=r["format"], frames=r["frames"],
                            duration_s=r["duration_s"], fps=r["fps"], width=r["width"],
                            height=r["height"], has_poses=bool(r["has_poses"]),
                            info=json.loads(r["info_json"]), camera=r["camera"],
                            topics=json.loads(r["topics_json"]),
                            geometry=json.loads(r["geometry_json"]))

    def recording(self, recording_id: int) -> RecordingRow:
        r = self._conn().execute("SELECT * FROM recordings WHERE id = ?",
                                 (recording_id,)).fetchone()
        if r is None:
            raise StoreError(f"no recording with id {recording_id} in the workspace", self.path)
        return self._recording_row(r)

    def recordings(self) -> list[RecordingRow]:
        rows = self._conn().execute("SELECT * FROM recordings ORDER BY name, id").fetchall()
        return [self._recording_row(r) for r in rows]

    def find_recording(self, name_or_path: str | Path) -> RecordingRow:
        """A registered recording by id, path (or a file with the same content), or name."""
        s = str(name_or_path)
        conn = self._conn()
        r = None
        if s.isdigit():
            r = conn.execute("SELECT * FROM recordings WHERE id = ?", (int(s),)).fetchone()
        p = Path(s)
        if r is None and p.exists():
            r = (conn.execute("SELECT * FROM recordings WHERE path IN (?, ?)",
                              (os.path.abspath(p), str(p.resolve()))).fetchone()
                 or conn.execute("SELECT * FROM recordings WHERE fingerprint = ?",
                                 (fingerprint_path(p),)).fetchone())
        if r is None:
            named = conn.execute("SELECT * FROM recordings WHERE name = ?", (s,)).fetchall() or \
                conn.execute("SELECT * FROM recordings WHERE name = ?", (p.name,)).fetchall()
            if len(named) > 1:
                raise StoreError(f"{len(named)} recordings are named {s!r}; give its id or "
                                 f"path instead (ids {', '.join(str(n['id']) for n in named)})",
                                 self.path)
            r = named[0] if named else None
        if r is None:
            raise StoreError(f"recording {s!r} is not in the workspace", self.path)
        return self._recording_row(r)

    def resolve_path(self, recording_id: int) -> Path:
        """The recording's file, or a clear error if it moved (register its new location)."""
        row = self.recording(recording_id)
        p = Path(row.path)
        if not p.exists():
            raise StoreError(f"recording {row.name!r} is no longer at {row.path}; pass its new "
                             "location (it is recognised by content and relinked)", p)
        if fingerprint_path(p) != row.fingerprint:
            raise StoreError(f"this file is no longer the recording labelled as {row.name!r} "
                             "(its content changed); pass the recording's current location "
                             "(it is recognised by content and relinked)", p)
        return p

    # -- track sets ----------------------------------------------------------------------------
    def save_track_set(self, recording_id: int, tracker: str, params: dict, crumbs) -> int:
        """A whole track set in one transaction (complete at once)."""
        with self.transaction():
            ts = self.begin_track_set(recording_id, tracker, params)
            self.append_track_chunk(ts, 0, crumbs)
            self.finish_track_set(ts)
        return ts

    def begin_track_set(self, recording_id: int, tracker: str, params: dict) -> int:
        """Start a run of the labeller: a track set written chunk by chunk, with its masks and
        waypoints staged beside the current labels (`put_masks(..., staged_for=id)`). All of
        it stays invisible until `finish_track_set` switches over.

        The run owns the recording until then: a run that is still alive elsewhere (same host:
        its process runs; another host: it wrote within `STALE_RUN_S`) makes this one refuse
        with a StoreError. What dead runs left (incomplete sets and their staged labels) is
        dropped here; `interrupted_runs` before this call says whether there was any."""
        with self.transaction() as conn:
            for r in conn.execute(_UNFINISHED_RUNS, (recording_id,)).fetchall():
                if _run_alive(r["owner"], r["heartbeat"]):
                    raise StoreError(f"another run is labelling this recording ({r['owner']}); "
                                     "let it finish, or stop it first", self.path)
            self._drop_dead_runs(conn, recording_id)
            cur = conn.execute("INSERT INTO track_sets(recording_id, tracker, params_json, data, "
                               "created_at, complete, owner, heartbeat) "
                               "VALUES (?, ?, ?, ?, ?, 0, ?, ?)",
                               (recording_id, tracker, json.dumps(params), b"", time.time(),
                                _OWNER, time.time()))
            return int(cur.lastrowid)

    def interrupted_runs(self, recording_id: int) -> int:
        """Runs of the labeller on this recording that died before finishing (their output is
        invisible and is dropped by the next run)."""
        rows = self.read(_UNFINISHED_RUNS, (recording_id,))
        return sum(1 for r in rows if not _run_alive(r["owner"], r["heartbeat"]))

    def drop_dead_runs(self, recording_id: int) -> int:
        """Drop what runs that died left on this recording (their incomplete track sets and,
        by cascade, their staged labels); a run still alive is left alone. Returns how many
        were dropped."""
        with self.transaction() as conn:
            return self._drop_dead_runs(conn, recording_id)

    @staticmethod
    def _drop_dead_runs(conn, recording_id: int) -> int:
        dead = [r["id"] for r in conn.execute(_UNFINISHED_RUNS, (recording_id,)).fetchall()
                if not _run_alive(r["owner"], r["heartbeat"])]
        conn.executemany("DELETE FROM track_sets WHERE id = ?", [(i,) for i in dead])
        return len(dead)

    def running_run(self, recording_id: int) -> str | None:
        """The owner (host:pid) of a labeller run on this recording that is running now."""
        rows = self.read(_UNFINISHED_RUNS, (recording_id,))
        return next((r["owner"] for r in rows if _run_alive(r["owner"], r["heartbeat"])), None)

    def append_track_chunk(self, track_set_id: int, first_crumb: int, crumbs) -> None:
        """Crumbs `first_crumb ...` of a set (a BandedTracks slice, or its
        `encode_track_chunk` bytes), in one transaction."""
        data = crumbs if isinstance(crumbs, bytes) else encode_track_chunk(crumbs)
        with self.transaction() as conn:
            self._own(conn, track_set_id)
            conn.execute("INSERT INTO track_chunks(track_set_id, first_crumb, data) "
                         "VALUES (?, ?, ?) ON CONFLICT(track_set_id, first_crumb) "
                         "DO UPDATE SET data = excluded.data", (track_set_id, int(first_crumb),
                                                                data))

    def _own(self, conn, track_set_id: int) -> None:
        """Check this run still owns its track set (a later run may have found it dead and
        dropped it) and keep its heartbeat."""
        cur = conn.execute("UPDATE track_sets SET heartbeat = ? WHERE id = ? AND complete = 0",
                           (time.time(), track_set_id))
        if cur.rowcount != 1:
            raise StoreError(f"this run's track set {track_set_id} is gone (dropped by another "
                             "run that found it stale); nothing was switched over", self.path)

    def finish_track_set(self, track_set_id: int) -> dict:
        """Switch a run over, in one transaction: its staged masks and waypoints replace the
        recording's, older track sets go, and undo entries that refer to them (crumb deletions
        and their refits) are dropped, so undo can never write an old run's labels over the
        new one. Returns {"replaced_runs", "dropped_undo_entries"}."""
        with self.transaction() as conn:
            self._own(conn, track_set_id)
            rid = int(conn.execute("SELECT recording_id FROM track_sets WHERE id = ?",
                                   (track_set_id,)).fetchone()[0])
            now = time.time()
            for prov in [p[0] for p in conn.execute(
                    "SELECT DISTINCT provenance FROM staged_masks WHERE track_set_id = ?",
                    (track_set_id,))]:
                conn.execute("DELETE FROM masks WHERE recording_id = ? AND provenance = ?",
                             (rid, prov))
                conn.execute("INSERT INTO masks(recording_id, frame, provenance, png, "
                             "quality_json, success, keyframe, updated_at) SELECT ?, frame, "
                             "provenance, png, quality_json, success, 0, ? FROM staged_masks "
                             "WHERE track_set_id = ? AND provenance = ?",
                             (rid, now, track_set_id, prov))
            for src in [p[0] for p in conn.execute(
                    "SELECT DISTINCT source FROM staged_waypoints WHERE track_set_id = ?",
                    (track_set_id,))]:
                conn.execute("DELETE FROM waypoints WHERE recording_id = ? AND source = ?",
                             (rid, src))
                conn.execute("INSERT INTO waypoints(recording_id, frame, source, data, complete) "
                             "SELECT ?, frame, source, data, complete FROM staged_waypoints "
                             "WHERE track_set_id = ? AND source = ?", (rid, track_set_id, src))
            conn.execute("DELETE FROM staged_masks WHERE track_set_id = ?", (track_set_id,))
            conn.execute("DELETE FROM staged_waypoints WHERE track_set_id = ?", (track_set_id,))
            conn.execute("UPDATE track_sets SET complete = 1, owner = '' WHERE id = ?",
                         (track_set_id,))
            replaced = conn.execute("DELETE FROM track_sets WHERE recording_id = ? AND id != ?",
                                    (rid, track_set_id)).rowcount
            dropped = 0
            if replaced:
                for h in conn.execute("SELECT id, changes FROM history WHERE recording_id = ?",
                                      (rid,)).fetchall():
                    touched = decode_changes(h["changes"])
                    if any(t == "track_sets" or (t == "masks" and k.get("provenance") in
                                                 STAGED_PROVENANCES) for t, k, _, _ in touched):
                        conn.execute("DELETE FROM history WHERE id = ?", (h["id"],))
                        dropped += 1
            return {"replaced_runs": int(replaced), "dropped_undo_entries": dropped}

    def has_track_set(self, recording_id: int) -> bool:
        """Is there a complete track set (the auto-labeller finished this recording)?"""
        return self._conn().execute("SELECT 1 FROM track_sets WHERE recording_id = ? AND "
                                    "complete = 1 LIMIT 1", (recording_id,)).fetchone() is not None

    def latest_track_set(self, recording_id: int) -> TrackSet | None:
        """The newest complete track set, its chunks joined in crumb order."""
        from ventura_viz.labels.breadcrumbs import concat_tracks

        r = self._latest_track_set_row(recording_id)
        if r is None:
            return None
        chunks = list(self._track_chunks(r))
        horizon = chunks[0].horizon if chunks else 1
        crumbs = concat_tracks(chunks, horizon)
        if r["disabled"] is not None:  # as a person left it
            crumbs.disabled = np.load(io.BytesIO(r["disabled"]))
        return TrackSet(id=r["id"], tracker=r["tracker"], params=json.loads(r["params_json"]),
                        crumbs=crumbs)

    def iter_track_chunks(self, recording_id: int) -> Iterator["BandedTracks"]:
        """The newest complete track set's chunks one at a time, in crumb order, with
        `disabled` as a person left it: for reading a long recording's crumbs front to back
        without holding them all (`latest_track_set` joins them). Nothing when the recording
        has no complete set."""
        r = self._latest_track_set_row(recording_id)
        if r is None:
            return
        disabled = np.load(io.BytesIO(r["disabled"])) if r["disabled"] is not None else None
        first = 0
        for chunk in self._track_chunks(r):
            n = len(chunk.seed_frame)
            if disabled is not None:
                chunk.disabled = disabled[first:first + n].copy()
            first += n
            yield chunk

    def _latest_track_set_row(self, recording_id: int):
        return self._conn().execute(
            "SELECT * FROM track_sets WHERE recording_id = ? AND complete = 1 "
            "ORDER BY id DESC LIMIT 1", (recording_id,)).fetchone()

    def _track_chunks(self, r) -> Iterator["BandedTracks"]:
        """A track set's stored parts in crumb order, decoded one at a time."""
        from ventura_viz.labels.breadcrumbs import BandedTracks

        if r["data"]:  # schema v1: the whole set in one blob
            blobs = iter([(r["data"],)])
        else:
            # the keys first, then each blob on its own: no statement stays open (holding a
            # read snapshot) while the caller works through the chunks
            conn = self._conn()
            firsts = [f for (f,) in conn.execute(
                "SELECT first_crumb FROM track_chunks WHERE track_set_id = ? "
                "ORDER BY first_crumb", (r["id"],))]
            blobs = (conn.execute("SELECT data FROM track_chunks WHERE track_set_id = ? AND "
                                  "first_crumb = ?", (r["id"], f)).fetchone() for f in firsts)
        for data in blobs:
            if data is None:   # a relabel replaced the set meanwhile
                raise StoreError("the recording was relabelled while its crumbs were read; "
                                 "run again")
            z = np.load(io.BytesIO(data[0]))
            yield BandedTracks(tracks=z["tracks"].astype(np.float32, copy=False),
                               visibility=z["visibility"], seed_frame=z["seed_frame"],
                               side=z["side"],
                               disabled=z["disabled"] if "disabled" in z  # as the labeller wrote
                               else np.zeros(z["seed_frame"].shape[0], bool))

    def delete_crumbs_and_refit(self, recording_id: int, track_set_id: int,
                                disabled: np.ndarray,
                                masks: dict[int, tuple[np.ndarray, dict, bool]]) -> None:
        """One undoable action: crumbs a person deleted, and the auto masks refitted without
        them."""
        buf = io.BytesIO()
        np.save(buf, np.asarray(disabled, bool))
        now = time.time()
        with self._edit(recording_id, "delete crumbs and refit") as e:
            e.update("track_sets", {"id": track_set_id}, {"disabled": buf.getvalue()})
            for f, (m, q, ok) in masks.items():
                key = {"recording_id": recording_id, "frame": int(f), "provenance": "auto"}
                e.put("masks", key, {**key, "png": encode_mask(m), "quality_json": json.dumps(q),
                                     "success": int(ok), "keyframe": 0, "updated_at": now})

    def delete_crumbs_in_rect(self, recording_id: int, frame: int,
                              rect: tuple[float, float, float, float]) -> dict:
        """Disable the crumbs `frame` sees inside the pixel rectangle (x0, y0, x1, y1) and
        refit every frame they touched with the track set's recorded mask settings: one
        undoable action. Returns {"deleted", "refit_frames", "frames"}."""
        from ventura_viz.labels.refit import (
            crumbs_in_rect,
            frames_seeing,
            ground_plane_of,
            mask_config_of,
            refit_frames,
        )

        row = self.recording(recording_id)
        if not 0 <= frame < row.frames:
            raise StoreError(f"frame {frame} is outside 0..{row.frames - 1}", row.path)
        if len(rect) != 4 or not all(np.isfinite(v) for v in rect):
            raise StoreError(f"the rectangle must be four finite pixel coordinates, not {rect}")
        ts = self.latest_track_set(recording_id)
        if ts is None:
            raise StoreError("has no breadcrumb tracks (auto-label it first)", row.path)
        crumbs = ts.crumbs
        hit = crumbs_in_rect(crumbs, frame, rect)
        if not len(hit):
            return {"deleted": 0, "refit_frames": 0, "frames": []}
        disabled = crumbs.disabled.copy()
        disabled[hit] = True
        crumbs.disabled = disabled
        frames = frames_seeing(crumbs, hit, row.frames)
        masks = refit_frames(crumbs, frames, (row.width, row.height), mask_config_of(ts.params),
                             ground_plane_of(ts.params), float(ts.params.get("seed_ahead_m", 0)))
        self.delete_crumbs_and_refit(recording_id, ts.id, disabled, masks)
        return {"deleted": int(len(hit)), "refit_frames": len(frames), "frames": frames}

    def crumb_counts(self, recording_id: int, frame: int | None = None) -> dict:
        """See `ventura_viz.labels.refit.crumb_counts`."""
        from ventura_viz.labels.refit import crumb_counts

        row = self.recording(recording_id)
        if frame is not None and not 0 <= frame < row.frames:
            raise StoreError(f"frame {frame} is outside 0..{row.frames - 1}", row.path)
        ts = self.latest_track_set(recording_id)
        return crumb_counts(ts.crumbs if ts else None, row.frames, frame)

    # -- masks ---------------------------------------------------------------------------------
    def put_masks(self, recording_id: int, provenance: str,
                  masks: dict[int, tuple[np.ndarray, dict, bool]], *,
                  replace_all: bool = False, staged_for: int | None = None) -> None:
        """Bulk write (auto-labeller, ground truth, predictions): {frame: (mask, quality, ok)}.

        With `staged_for` (a track set begun with `begin_track_set`) the masks wait beside the
        current ones until that run finishes; `replace_all` is then implied by the switch."""
        _check(provenance, PROVENANCES, "provenance")
        now = time.time()
        with self.transaction() as conn:
            if staged_for is not None:
                _check(provenance, STAGED_PROVENANCES, "staged provenance")
                self._own(conn, staged_for)
                conn.executemany(
                    "INSERT INTO staged_masks(track_set_id, frame, provenance, png, quality_json, "
                    "success) VALUES (?, ?, ?, ?, ?, ?) ON CONFLICT(track_set_id, frame, "
                    "provenance) DO UPDATE SET png = excluded.png, quality_json = "
                    "excluded.quality_json, success = excluded.success",
                    [(staged_for, int(f), provenance, _mask_png(m), json.dumps(q), int(ok))
                     for f, (m, q, ok) in masks.items()])
                return
            if replace_all:
                conn.execute("DELETE FROM masks WHERE recording_id = ? AND provenance = ?",
                             (recording_id, provenance))
            conn.executemany(
                "INSERT INTO masks(recording_id, frame, provenance, png, quality_json, "
                "success, keyframe, updated_at) VALUES (?, ?, ?, ?, ?, ?, 0, ?) "
                "ON CONFLICT(recording_id, frame, provenance) DO UPDATE SET png = excluded.png, "
                "quality_json = excluded.quality_json, success = excluded.success, "
                "keyframe = 0, updated_at = excluded.updated_at",
                [(recording_id, int(f), provenance, _mask_png(m), json.dumps(q), int(ok), now)
                 for f, (m, q, ok) in masks.items()])

    def set_mask(self, recording_id: int, frame: int, mask: np.ndarray, *,
                 action: str = "edit mask", quality: dict | None = None) -> None:
        """A person's corrected mask for one frame (an edited keyframe), undoable."""
        key = {"recording_id": recording_id, "frame": int(frame), "provenance": "edited"}
        with self._edit(recording_id, action) as e:
            e.put("masks", key, {**key, "png": encode_mask(mask),
                                 "quality_json": json.dumps(quality or {}), "success": 1,
                                 "keyframe": 1, "updated_at": time.time()})

    def reset_mask(self, recording_id: int, frame: int) -> bool:
        """Drop the edited mask so the auto mask is the label again, with the masks propagated
        from it (one undo entry). Returns False if there was no edited mask."""
        key = {"recording_id": recording_id, "frame": int(frame), "provenance": "edited"}
        with self._edit(recording_id, "reset to auto mask") as e:
            if not e.put("masks", key, None):
                return False
            for f in self.propagated_from(recording_id, frame, conn=e.conn):
                e.put("masks", {**key, "frame": f, "provenance": "propagated"}, None)
            return True

    def put_propagated(self, recording_id: int, masks: dict[int, tuple[np.ndarray, dict]], *,
                       clear: Sequence[int] = (), action: str = "propagate mask") -> int:
        """Masks carried from edited keyframes ({frame: (mask, quality)}), replacing what was
        propagated to the frames in `clear`; one undo entry. Returns the frames written."""
        now = time.time()
        with self._edit(recording_id, action) as e:
            for f in sorted(set(int(x) for x in clear) - set(int(x) for x in masks)):
                e.put("masks", {"recording_id": recording_id, "frame": f,
                                "provenance": "propagated"}, None)
            for f, (mask, quality) in sorted(masks.items()):
                key = {"recording_id": recording_id, "frame": int(f), "provenance": "propagated"}
                e.put("masks", key, {**key, "png": encode_mask(mask),
                                     "quality_json": json.dumps(quality), "success": 1,
                                     "keyframe": 0, "updated_at": now})
        return len(masks)

    def propagated_from(self, recording_id: int, keyframe: int, *, conn=None) -> list[int]:
        """Frames whose propagated mask was carried from `keyframe`."""
        rows = (conn or self._conn()).execute(
            "SELECT frame, quality_json FROM masks WHERE recording_id = ? AND provenance = "
            "'propagated'", (recording_id,)).fetchall()
        return sorted(int(r["frame"]) for r in rows
                      if int(keyframe) in json.loads(r["quality_json"]).get("from", []))

    def get_mask(self, recording_id: int, frame: int, provenance: str | None = None
                 ) -> tuple[np.ndarray, str, dict] | None:
        """(mask bool H x W, provenance, quality). Without `provenance`: the label (edited, else
        auto)."""
        got = self.get_mask_png(recording_id, frame, provenance)
        return None if got is None else (decode_mask(got[0]), got[1], got[2])

    def get_mask_png(self, recording_id: int, frame: int, provenance: str | None = None
                     ) -> tuple[bytes, str, dict] | None:
        """`get_mask` without decoding: the mask as stored, a PNG that `encode_mask` wrote
        (every mask enters the store through it), so an export can copy it."""
        conn = self._conn()
        for prov in ([provenance] if provenance else LABEL_PRIORITY):
            r = conn.execute("SELECT png, quality_json, success FROM masks WHERE recording_id = ? "
                             "AND frame = ? AND provenance = ?",
                             (recording_id, int(frame), prov)).fetchone()
            if r is not None:
                q = json.loads(r["quality_json"])
                q["success"] = bool(r["success"])
                return bytes(r["png"]), prov, q
        return None

    def mask_table(self, recording_id: int) -> dict[str, dict[int, dict]]:
        """Per provenance: {frame: {success, keyframe, quality}} without decoding images."""
        out: dict[str, dict[int, dict]] = {p: {} for p in PROVENANCES}
        for r in self._conn().execute("SELECT frame, provenance, success, keyframe, quality_json "
                                      "FROM masks WHERE recording_id = ?", (recording_id,)):
            out[r["provenance"]][r["frame"]] = {"success": bool(r["success"]),
                                                "keyframe": bool(r["keyframe"]),
                                                "quality": json.loads(r["quality_json"])}
        return out

    def mask_frames(self, recording_id: int) -> dict[str, set[int]]:
        """Per provenance: the frames that have a mask (`mask_table` without each mask's
        parsed quality, which costs about a kilobyte a frame on a long recording)."""
        out: dict[str, set[int]] = {p: set() for p in PROVENANCES}
        for frame, prov in self._conn().execute(
                "SELECT frame, provenance FROM masks WHERE recording_id = ?", (recording_id,)):
            out[prov].add(frame)
        return out

    # -- captions ------------------------------------------------------------------------------
    def add_caption(self, recording_id: int, text: str, frame_start: int, frame_end: int, *,
                    kind: str = "human", task_type: str | None = None,
                    author: str | None = None, history: bool = True) -> int:
        _check(kind, CAPTION_KINDS, "caption kind")
        text = _clean_text(text)
        if frame_end < frame_start:
            raise StoreError(f"caption frame range {frame_start}..{frame_end} is empty")
        now = time.time()
        row = {"recording_id": recording_id, "frame_start": int(frame_start),
               "frame_end": int(frame_end), "text": text, "kind": kind, "task_type": task_type,
               "author": author or self.author, "created_at": now, "edited_at": now,
               "deleted": 0}
        ctx = self._edit(recording_id, "add caption") if history else _plain(self)
        with ctx as e:
            cur = e.conn.execute(
                f"INSERT INTO captions({', '.join(row)}) VALUES ({', '.join('?' * len(row))})",
                tuple(row.values()))
            cid = int(cur.lastrowid)
            if history:
                e.changes.append(("captions", {"id": cid}, None, {"id": cid, **row}))
            return cid

    def edit_caption(self, caption_id: int, *, text: str | None = None,
                     task_type: str | None = None, frame_start: int | None = None,
                     frame_end: int | None = None) -> int:
        """Change a caption. A new text also drops (deletes, undoably, in the same edit) the
        generated variants of the old one: the augmented captions over the same frames,
        which is where variants are made; exported beside the new text they would teach
        another instruction. Returns how many were dropped."""
        cap = self.caption(caption_id)
        text = None if text is None else _clean_text(text)
        stale = []
        if text is not None and text != cap.text and cap.kind != "augmented":
            stale = [c.id for c in self.captions(cap.recording_id, include_deleted=False)
                     if c.kind == "augmented" and c.id != caption_id and
                     (c.frame_start, c.frame_end) == (cap.frame_start, cap.frame_end)]
        changes: dict[str, Any] = {"edited_at": time.time()}
        if text is not None:
            changes["text"] = text
            if cap.kind != "human":
                changes["kind"] = "human"  # a person rewrote it
                changes["author"] = self.author
        if task_type is not None:
            changes["task_type"] = task_type
        if frame_start is not None:
            changes["frame_start"] = int(frame_start)
        if frame_end is not None:
            changes["frame_end"] = int(frame_end)
        with self._edit(cap.recording_id, "edit caption") as e:
            e.update("captions", {"id": caption_id}, changes)
            for vid in stale:
                e.update("captions", {"id": vid}, {"deleted": 1, "edited_at": changes["edited_at"]})
        return len(stale)

    def delete_caption(self, caption_id: int) -> None:
        cap = self.caption(caption_id)
        with self._edit(cap.recording_id, "delete caption") as e:
            e.update("captions", {"id": caption_id}, {"deleted": 1, "edited_at": time.time()})

    def caption(self, caption_id: int) -> Caption:
        r = self._conn().execute("SELECT * FROM captions WHERE id = ?", (caption_id,)).fetchone()
        if r is None:
            raise StoreError(f"no caption with id {caption_id}")
        return _caption(r)

    def captions(self, recording_id: int, frame: int | None = None, *,
                 include_deleted: bool = False) -> list[Caption]:
        q = "SELECT * FROM captions WHERE recording_id = ?"
        args: list[Any] = [recording_id]
        if frame is not None:
            q += " AND frame_start <= ? AND frame_end >= ?"
            args += [int(frame), int(frame)]
        if not include_deleted:
            q += " AND deleted = 0"
        q += " ORDER BY CASE kind WHEN 'human' THEN 0 WHEN 'seed' THEN 1 ELSE 2 END, id"
        return [_caption(r) for r in self._conn().execute(q, args)]

    # -- waypoints -----------------------------------------------------------------------------
    def put_waypoints(self, recording_id: int, source: str,
                      waypoints: dict[int, tuple[np.ndarray, bool]], *,
                      staged_for: int | None = None) -> None:
        """{frame: (waypoints (count, 3) robot frame metres, complete)}; `staged_for` as in
        `put_masks`."""
        rows = [(int(f), source, np.asarray(w, np.float32).reshape(-1, 3).tobytes(), int(ok))
                for f, (w, ok) in waypoints.items()]
        with self.transaction() as conn:
            if staged_for is not None:
                self._own(conn, staged_for)
                conn.executemany(
                    "INSERT INTO staged_waypoints(track_set_id, frame, source, data, complete) "
                    "VALUES (?, ?, ?, ?, ?) ON CONFLICT(track_set_id, frame, source) DO UPDATE "
                    "SET data = excluded.data, complete = excluded.complete",
                    [(staged_for, *r) for r in rows])
                return
            conn.executemany(
                "INSERT INTO waypoints(recording_id, frame, source, data, complete) "
                "VALUES (?, ?, ?, ?, ?) ON CONFLICT(recording_id, frame, source) DO UPDATE SET "
                "data = excluded.data, complete = excluded.complete",
                [(recording_id, *r) for r in rows])

    def get_waypoints(self, recording_id: int, frame: int, source: str = "odometry"
                      ) -> tuple[np.ndarray, bool] | None:
        """(waypoints (count, 3) float32, complete) or None."""
        r = self._conn().execute("SELECT data, complete FROM waypoints WHERE recording_id = ? AND "
                                 "frame = ? AND source = ?",
                                 (recording_id, int(frame), source)).fetchone()
        if r is None:
            return None
        return np.frombuffer(r["data"], np.float32).reshape(-1, 3).copy(), bool(r["complete"])

    def waypoint_frames(self, recording_id: int, source: str = "odometry") -> set[int]:
        return {r[0] for r in self._conn().execute(
            "SELECT frame FROM waypoints WHERE recording_id = ? AND source = ?",
            (recording_id, source))}

    # -- planner runs --------------------------------------------------------------------------
    def add_planner_run(self, recording_id: int, frame: int, *, instruction: str,
                        settings: dict, mask: np.ndarray, likelihood: np.ndarray,
                        waypoints: np.ndarray | None, ms: float) -> int:
        """Keep one run of the planner on a frame (the app's Plan tab): what was asked, with
        which settings, and what came out. Not an undoable edit: runs are a log."""
        lik = np.clip(np.asarray(likelihood, np.float64), 0, 1)
        ok, png16 = cv2.imencode(".png", np.round(lik * 65535).astype(np.uint16))
        if not ok:
            raise StoreError("likelihood PNG encoding failed")
        wp = None if waypoints is None else np.asarray(waypoints, np.float32).reshape(-1, 3)
        with self.transaction() as conn:
            cur = conn.execute(
                "INSERT INTO planner_runs(recording_id, frame, instruction, settings_json, mask, "
                "likelihood, waypoints, ms, author, created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, "
                "?, ?)", (recording_id, int(frame), str(instruction), json.dumps(settings),
                          encode_mask(mask), png16.tobytes(),
                          None if wp is None else wp.tobytes(), float(ms), self.author,
                          time.time()))
            return int(cur.lastrowid)

    def planner_runs(self, recording_id: int, frame: int | None = None) -> list[dict]:
        """Runs oldest first: {id, frame, instruction, settings, mask, likelihood, waypoints,
        ms, author, created_at}, arrays decoded."""
        q = "SELECT * FROM planner_runs WHERE recording_id = ?"
        args: list[Any] = [recording_id]
        if frame is not None:
            q += " AND frame = ?"
            args.append(int(frame))
        out = []
        for r in self.read(q + " ORDER BY id", args):
            lik = cv2.imdecode(np.frombuffer(r["likelihood"], np.uint8), cv2.IMREAD_UNCHANGED)
            out.append({"id": r["id"], "frame": r["frame"], "instruction": r["instruction"],
                        "settings": json.loads(r["settings_json"]),
                        "mask": decode_mask(r["mask"]),
                        "likelihood": lik.astype(np.float32) / 65535.0,
                        "waypoints": (None if r["waypoints"] is None else
                                      np.frombuffer(r["waypoints"], np.float32).reshape(-1, 3)
                                      .copy()),
                        "ms": r["ms"], "author": r["author"], "created_at": r["created_at"]})
        return out

    # -- review --------------------------------------------------------------------------------
    def set_review(self, recording_id: int, frame_start: int, frame_end: int, status: str, *,
                   note: str = "") -> int:
        """Mark a frame range; the latest review covering a frame decides its status."""
        _check(status, REVIEW_STATUSES, "review status")
        if frame_end < frame_start:
            raise StoreError(f"review frame range {frame_start}..{frame_end} is empty")
        row = {"recording_id": recording_id, "frame_start": int(frame_start),
               "frame_end": int(frame_end), "status": status,
               "note": _clean_text(note, True, "review note"),
               "author": self.author, "created_at": time.time()}
        with self._edit(recording_id, f"mark {status}") as e:
            cur = e.conn.execute(
                f"INSERT INTO reviews({', '.join(row)}) VALUES ({', '.join('?' * len(row))})",
                tuple(row.values()))
            rid = int(cur.lastrowid)
            e.changes.append(("reviews", {"id": rid}, None, {"id": rid, **row}))
            return rid

    def review_status(self, recording_id: int, frames: int | None = None) -> np.ndarray:
        """Per-frame status as an array of strings ('unreviewed', 'accepted', 'rejected')."""
        n = frames if frames is not None else self.recording(recording_id).frames
        status = np.full(n, "unreviewed", dtype="<U10")
        for r in self._conn().execute("SELECT frame_start, frame_end, status FROM reviews WHERE "
                                      "recording_id = ? ORDER BY id", (recording_id,)):
            status[max(r["frame_start"], 0): min(r["frame_end"], n - 1) + 1] = r["status"]
        return status

    def review_notes(self, recording_id: int, frame: int) -> list[str]:
        return [r[0] for r in self._conn().execute(
            "SELECT note FROM reviews WHERE recording_id = ? AND frame_start <= ? AND "
            "frame_end >= ? AND note != '' ORDER BY id", (recording_id, frame, frame))]


class _EditRecorder:
    """Collects (table, key, before, after) for one history entry while applying changes."""

    def __init__(self, store: LabelStore, conn: sqlite3.Connection):
        self.store, self.conn = store, conn
        self.changes: list[tuple[str, dict, dict | None, dict | None]] = []

    def put(self, table: str, key: dict, row: dict | None) -> bool:
        before = self.store._row(self.conn, table, key)
        if before is None and row is None:
            return False
        self.store._put_row(self.conn, table, key, row)
        self.changes.append((table, key, before, self.store._row(self.conn, table, key)))
        return True

    def update(self, table: str, key: dict, values: dict) -> None:
        before = self.store._row(self.conn, table, key)
        if before is None:
            raise StoreError(f"{table} row {key} does not exist")
        self.put(table, key, {**before, **values})


@contextlib.contextmanager
def _plain(store: LabelStore):
    with store.transaction() as conn:
        yield _EditRecorder(store, conn)


_OWNER = f"{socket.gethostname()}:{os.getpid()}"
# A recording's labeller runs that have not switched over (running, or left by dead ones).
_UNFINISHED_RUNS = ("SELECT id, owner, heartbeat FROM track_sets WHERE recording_id = ? AND "
                    "complete = 0")
STALE_RUN_S = 600.0  # a run on another host that has not written for this long is dead


def _run_alive(owner: str, heartbeat: float) -> bool:
    """Is the labeller run `owner` (host:pid) still running? A run writes at least every
    tracking window; one silent for `STALE_RUN_S` is dead whatever its pid (pids get reused).
    This process's own leftovers are dead (one process runs one labeller per recording)."""
    host, _, pid = owner.rpartition(":")
    if not pid.isdigit() or time.time() - heartbeat > STALE_RUN_S:
        return False
    if host == socket.gethostname():
        return int(pid) != os.getpid() and pid_alive(int(pid))
    return True


def _unique_name(path: Path, camera: str, taken: set[str]) -> str:
    """The recording's name: the file name (with the camera when one was chosen), told apart
    from another recording's by its folder (`ep (b).mcap`), then by a number."""
    def named(stem: str) -> str:
        base = f"{stem}{path.suffix}"
        return base if not camera else f"{base} [{camera}]"

    options = [named(path.stem), named(f"{path.stem} ({path.parent.name})")]
    options += [named(f"{path.stem} ({path.parent.name} {k})") for k in range(2, 1000)]
    return next(n for n in options if n not in taken)


def _same_recording(rows: list, camera: str):
    """Among the rows of one file, the one for `camera` (an image topic, '' = auto-detected):
    the row chosen with that topic, or the auto-detected one when that resolved to it."""
    exact = [r for r in rows if r["camera"] == camera]
    if exact or not camera:
        return exact[0] if exact else None
    return next((r for r in rows if r["camera"] == "" and
                 json.loads(r["info_json"]).get("image_topic") == camera), None)


def _caption(r: sqlite3.Row) -> Caption:
    return Caption(id=r["id"], recording_id=r["recording_id"], frame_start=r["frame_start"],
                   frame_end=r["frame_end"], text=r["text"], kind=r["kind"],
                   task_type=r["task_type"], author=r["author"], created_at=r["created_at"],
                   edited_at=r["edited_at"], deleted=bool(r["deleted"]))


def _check(value: str, allowed: Sequence[str], what: str) -> None:
    if value not in allowed:
        raise StoreError(f"{what} must be one of {', '.join(allowed)}, not {value!r}")


def _clean_text(text: str, allow_empty: bool = False, what: str = "caption text") -> str:
    """Captions and notes are plain text: strip control characters, cap the length."""
    t = "".join(ch for ch in str(text) if ch == "\n" or ch >= " ").strip()
    if not t and not allow_empty:
        raise StoreError(f"{what} is empty")
    if len(t) > 2000:
        raise StoreError(f"{what} is longer than 2000 characters ({len(t)})")
    return t


def _statements(script: str) -> list[str]:
    """Split a migration script into statements (executescript would commit implicitly)."""
    lines = [ln.split("--")[0] for ln in script.splitlines()]
    return [s.strip() for s in "\n".join(lines).split(";") if s.strip()]


# -- history as data -------------------------------------------------------------------------
def _to_json(value: Any) -> Any:
    if isinstance(value, (bytes, bytearray, memoryview)):
        return {"$bytes": base64.b64encode(bytes(value)).decode("ascii")}
    if isinstance(value, dict):
        return {k: _to_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_to_json(v) for v in value]
    return value


def _from_json(value: Any) -> Any:
    if isinstance(value, dict):
        if set(value) == {"$bytes"}:
            return base64.b64decode(value["$bytes"])
        return {k: _from_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_from_json(v) for v in value]
    return value


def encode_changes(changes: list) -> bytes:
    """History entry as JSON: [[table, key, before_row, after_row], ...], blobs in base64."""
    return json.dumps(_to_json([list(c) for c in changes])).encode()


def decode_changes(data: bytes) -> list[tuple[str, dict, dict | None, dict | None]]:
    """The inverse of `encode_changes`, checked: only known tables and column names."""
    try:
        items = _from_json(json.loads(bytes(data).decode()))
    except (ValueError, UnicodeDecodeError) as exc:
        raise StoreError(f"an undo entry is not valid JSON ({exc})") from exc
    out = []
    for table, key, before, after in items:
        if table not in KEYS:
            raise StoreError(f"an undo entry names an unknown table {table!r}")
        for row in (key, before, after):
            if row is not None and not all(str(c).isidentifier() for c in row):
                raise StoreError("an undo entry has an invalid column name")
        out.append((table, key, before, after))
    return out


def _touched(action: str, changes: list) -> dict:
    frames = sorted({int(r["frame"]) for _, _, b, a in changes for r in (b, a)
                     if r is not None and "frame" in r})
    ranges = sorted({(int(r["frame_start"]), int(r["frame_end"])) for _, _, b, a in changes
                     for r in (b, a) if r is not None and "frame_start" in r})
    return {"action": action, "frames": frames, "ranges": [list(r) for r in ranges],
            "tables": sorted({t for t, *_ in changes})}


def _history_to_json(conn: sqlite3.Connection) -> None:
    """Schema 3: pickled history entries become JSON. They are read with an unpickler that
    builds plain data only; an entry asking for anything else is dropped, not run."""
    from ventura_viz.io.safe_pickle import load_data_pickle

    for row in conn.execute("SELECT id, changes FROM history").fetchall():
        try:
            changes = load_data_pickle(bytes(row[1]))
            data = encode_changes(changes)
        except Exception:  # unsafe or unreadable: the undo step is lost, nothing runs
            conn.execute("DELETE FROM history WHERE id = ?", (row[0],))
            continue
        conn.execute("UPDATE history SET changes = ? WHERE id = ?", (data, row[0]))


POST_MIGRATIONS = {3: _history_to_json}


def in_use_path(db_path: Path) -> Path:
    """A lock file beside the database: every open store holds a shared lock on it, so
    `workspace recover` can tell that an app or a job still has the database open. A separate
    file (flock, not POSIX locks on the database itself, which SQLite owns)."""
    return Path(db_path).with_name(f".{Path(db_path).name}.inuse")


def _hold_in_use(db_path: Path) -> int | None:
    import fcntl

    try:
        fd = os.open(in_use_path(db_path), os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        return None  # a read-only workspace: nothing can replace the database either
    try:
        fcntl.flock(fd, fcntl.LOCK_SH)
    except OSError:
        os.close(fd)
        return None
    return fd

"""Check, back up and recover a workspace's label database.

- `check_store`: SQLite's `PRAGMA integrity_check` plus row counts, without writing anything.
- `backup_store`: a consistent copy of a live database through SQLite's online backup API
  (safe while the app or a labeller writes), published atomically.
- `recover_store`: a new database from a damaged one, by SQLite's own recovery (the `sqlite3`
  shell's `.recover`) when that program is installed, else by salvaging every row that can still
  be read, table by table (rows on damaged pages are skipped by bisecting rowid ranges); or from
  a backup; or an empty one on request. The damaged file is always kept beside it
  (`labels.sqlite.damaged-TIME`), never deleted.

Stop the app and any running job on the workspace before recovering: the database file is
replaced.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sqlite3
import subprocess
import time
from pathlib import Path

from ventura_viz.procs import pid_alive
from ventura_viz.store.label_store import (
    POST_MIGRATIONS,
    LabelStore,
    StoreError,
    in_use_path,
)
from ventura_viz.store.schema import SCHEMA_VERSION

# Tables in the order their rows are copied (parents before children).
TABLES = ("meta", "recordings", "track_sets", "track_chunks", "staged_masks", "staged_waypoints",
          "masks", "captions", "waypoints", "reviews", "history", "planner_runs")


def _open_ro(db: Path) -> sqlite3.Connection:
    conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=30.0)
    conn.row_factory = sqlite3.Row
    return conn


@contextlib.contextmanager
def _leaves_no_trace(db: Path):
    """A read-only look at a WAL database makes SQLite create its -wal and -shm files, and a
    read-only connection cannot remove them: remove them after, when they were not there
    before (then no other connection had the database open)."""
    sides = [Path(f"{db}{suffix}") for suffix in ("-wal", "-shm")]
    existed = [p.exists() for p in sides]
    try:
        yield
    finally:
        if not any(existed):
            for p in sides:
                if p.exists() and (p.name.endswith("-shm") or p.stat().st_size == 0):
                    p.unlink(missing_ok=True)


def _tables(conn: sqlite3.Connection) -> list[str]:
    try:
        names = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    except sqlite3.DatabaseError:
        return list(TABLES)  # the schema page itself is damaged: try every known table
    return [t for t in TABLES if t in names]


def check_store(db: str | Path) -> dict:
    """{path, size_bytes, wal_bytes, ok, problems, schema_version, rows: {table: n or error}}."""
    db = Path(db)
    if not db.is_file():
        raise StoreError("label database is missing", db)
    wal = db.with_name(db.name + "-wal")   # committed rows not yet moved into the main file
    out: dict = {"path": str(db), "size_bytes": db.stat().st_size,
                 "wal_bytes": wal.stat().st_size if wal.is_file() else 0, "ok": False,
                 "problems": [], "schema_version": None, "rows": {}}
    if out["size_bytes"] == 0:
        out["problems"] = ["the file is empty (0 bytes)"]
        return out
    with _leaves_no_trace(db):
        return _check(db, out)


def _check(db: Path, out: dict) -> dict:
    try:
        conn = _open_ro(db)
        out["problems"] = [r[0] for r in conn.execute("PRAGMA integrity_check(100)")
                           if r[0] != "ok"]
    except sqlite3.DatabaseError as exc:
        out["problems"] = [f"not readable as an SQLite database ({exc})"]
        return out
    with contextlib.suppress(sqlite3.DatabaseError):
        row = conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        out["schema_version"] = int(row[0]) if row else None
    for t in _tables(conn):
        try:
            out["rows"][t] = int(conn.execute(f"SELECT COUNT(*) FROM {t}").fetchone()[0])
        except sqlite3.DatabaseError as exc:
            out["rows"][t] = f"unreadable ({exc})"
    conn.close()
    out["ok"] = not out["problems"]
    return out


def backup_store(db: str | Path, dest: str | Path) -> Path:
    """Copy a (possibly live) database to `dest` with SQLite's online backup."""
    db, dest = Path(db), Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".{dest.name}.partial")
    tmp.unlink(missing_ok=True)
    try:
        src = sqlite3.connect(db, timeout=30.0)
        out = sqlite3.connect(tmp)
        with out:
            src.backup(out)
        out.close()
        src.close()
        os.replace(tmp, dest)
    except sqlite3.Error as exc:
        tmp.unlink(missing_ok=True)
        raise StoreError(f"backup failed ({exc})", db) from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return dest


def _copy_rows(src: sqlite3.Connection, dst: sqlite3.Connection, table: str) -> tuple[int, int]:
    """Copy the readable rows of `table`; returns (copied, rowids that failed to read). Rows on
    a damaged page are found by bisecting rowid ranges until single rows fail."""
    try:
        cols = [r[1] for r in src.execute(f"PRAGMA table_info({table})")]
        dst_cols = {r[1] for r in dst.execute(f"PRAGMA table_info({table})")}
    except sqlite3.DatabaseError:
        return 0, 1
    cols = [c for c in cols if c in dst_cols]
    if not cols:
        return 0, 0
    insert = (f"INSERT OR IGNORE INTO {table} ({', '.join(cols)}) "
              f"VALUES ({', '.join('?' * len(cols))})")
    select = f"SELECT {', '.join(cols)} FROM {table}"
    try:
        rows = src.execute(select).fetchall()
        dst.executemany(insert, [tuple(r) for r in rows])
        return len(rows), 0
    except sqlite3.DatabaseError:
        pass
    try:
        hi = int(src.execute(f"SELECT max(rowid) FROM {table}").fetchone()[0] or 0)
    except sqlite3.DatabaseError:
        hi = 1 << 24
    copied, lost = 0, 0
    stack = [(1, hi)]
    while stack:
        a, b = stack.pop()
        try:
            rows = src.execute(f"{select} WHERE rowid BETWEEN ? AND ?", (a, b)).fetchall()
        except sqlite3.DatabaseError:
            if a == b:
                lost += 1
            else:
                m = (a + b) // 2
                stack += [(m + 1, b), (a, m)]
            continue
        dst.executemany(insert, [tuple(r) for r in rows])
        copied += len(rows)
    return copied, lost


def _salvage(db: Path, out: Path) -> dict:
    LabelStore(out, create=True).close()  # today's schema, empty
    src = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    dst = sqlite3.connect(out, isolation_level=None)
    dst.execute("PRAGMA foreign_keys = OFF")  # children of a lost parent are kept, not lost
    report = {}
    try:
        row = src.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        version = int(row[0]) if row else 0
    except (sqlite3.DatabaseError, ValueError):
        version = SCHEMA_VERSION
    dst.execute("BEGIN")
    for t in TABLES:
        if t == "meta":
            continue
        try:  # what the damaged table says it holds (a damaged b-tree may not know)
            before = int(src.execute(f"SELECT COUNT(*) FROM {t}").fetchone()[0])
        except sqlite3.DatabaseError:
            before = None
        copied, failed = _copy_rows(src, dst, t)
        report[t] = {"rows": copied, "rows_before": before,
                     "rows_lost": None if before is None else max(0, before - copied),
                     "unreadable_rowids": failed}
    with contextlib.suppress(sqlite3.DatabaseError):  # ids of lost rows stay used
        for name, seq in src.execute("SELECT name, seq FROM sqlite_sequence").fetchall():
            dst.execute("UPDATE sqlite_sequence SET seq = max(seq, ?) WHERE name = ?",
                        (seq, name))
    for v in range(version + 1, SCHEMA_VERSION + 1):  # rows copied from an older schema
        if v in POST_MIGRATIONS:
            POST_MIGRATIONS[v](dst)
    dst.execute("COMMIT")
    src.close()
    dst.close()
    return report


def _sqlite_recover(db: Path, out: Path) -> tuple[dict | None, str]:
    """SQLite's own `.recover` (sqlite3 shell >= 3.29) into `out`: (tables, "") or (None, why
    it could not be used)."""
    exe = shutil.which("sqlite3")
    if exe is None:
        return None, "the sqlite3 program is not installed (apt-get install sqlite3)"
    try:
        dump = subprocess.run([exe, str(db), ".recover"], capture_output=True, timeout=3600)
        if dump.returncode != 0:
            raise subprocess.SubprocessError(dump.stderr.decode(errors="replace").strip())
        load = subprocess.run([exe, str(out)], input=dump.stdout, capture_output=True,
                              timeout=3600)
        if load.returncode != 0:
            raise subprocess.SubprocessError(load.stderr.decode(errors="replace").strip())
    except (subprocess.SubprocessError, OSError) as exc:
        out.unlink(missing_ok=True)
        return None, f"sqlite3 .recover failed ({' '.join(str(exc).split())[:200]})"
    conn = sqlite3.connect(out)
    try:
        version = conn.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
    except sqlite3.DatabaseError:
        version = None
    report = {}
    for t in TABLES:
        with contextlib.suppress(sqlite3.DatabaseError):
            report[t] = {"rows": int(conn.execute(f"SELECT COUNT(*) FROM {t}").fetchone()[0])}
    conn.close()
    if version is None:  # the schema did not survive: fall back to row salvage
        out.unlink(missing_ok=True)
        return None, "sqlite3 .recover lost the schema"
    return report, ""


def _refuse_if_in_use(db: Path) -> int | None:
    """An exclusive lock on the store's in-use file, or a StoreError when an app or a job has
    the database open (replacing it under them would send their writes to the old file)."""
    import fcntl

    from ventura_viz.store.label_store import in_use_path

    try:
        fd = os.open(in_use_path(db), os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise StoreError("the label database is open in another process (the app or a job); "
                         "stop it first, then recover", db) from None
    return fd


def recover_store(root: str | Path, *, from_backup: str | Path | None = None,
                  empty: bool = False, method: str = "auto", force: bool = False) -> dict:
    """Replace the workspace's damaged `labels.sqlite` with a recovered one.

    Args:
        root: the workspace folder.
        from_backup: a backup file to restore (`latest`: the newest in WS/backups/).
        empty: start with an empty database (the damaged file is kept beside it).
        force: with `from_backup` / `empty`, replace even a healthy database (it is kept
            beside it as `labels.sqlite.replaced-TIME`).
        method: `auto` (SQLite's `.recover` when the `sqlite3` program exists, else
            `salvage`), `sqlite` or `salvage`.

    Returns:
        {method, kept_damaged_file, tables: {table: {rows, ...}}, check}.
    """
    root = Path(root)
    db = root / "labels.sqlite"
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for stale in [*root.glob(".labels.sqlite.recovering-*"),   # what a killed recover left
                  *root.glob("..labels.sqlite.recovering-*.inuse")]:
        pid = stale.name.split("recovering-")[1].split("-")[0].split(".")[0]
        if pid.isdigit() and not pid_alive(int(pid)):
            stale.unlink(missing_ok=True)
    new = root / f".labels.sqlite.recovering-{os.getpid()}"
    for p in (new, Path(f"{new}-wal"), Path(f"{new}-shm")):
        p.unlink(missing_ok=True)
    report: dict = {"method": None, "kept_damaged_file": None, "tables": {}}
    lock = _refuse_if_in_use(db)
    healthy = db.exists() and db.stat().st_size > 0 and check_store(db)["ok"]
    if healthy and (from_backup is not None or empty) and not force:
        if lock is not None:
            os.close(lock)
        raise StoreError("the label database is healthy (workspace check: ok); replacing it "
                         f"with {'a backup' if from_backup is not None else 'an empty one'} "
                         "would drop the work done since; add --force to do it anyway (it is "
                         "kept beside it)", db)
    try:
        if from_backup is not None:
            src = Path(from_backup)
            if str(from_backup) == "latest":
                found = sorted((root / "backups").glob("labels-*.sqlite"))
                if not found:
                    raise StoreError("no backups in this workspace (make one with "
                                     "`ventura-viz workspace backup`)", root / "backups")
                src = found[-1]
            if not check_store(src)["ok"]:
                raise StoreError("the backup is damaged too; choose another", src)
            shutil.copyfile(src, new)
            report["method"] = f"backup {src.name}"
        elif empty:
            LabelStore(new, create=True).close()
            report["method"] = "empty"
        else:
            if not db.exists() or db.stat().st_size == 0:
                raise StoreError("nothing to recover: the database is missing or empty; use "
                                 "--from-backup or --empty", db)
            if check_store(db)["ok"]:
                raise StoreError("the label database is healthy (workspace check: ok); nothing "
                                 "to recover", db)
            tables, why = (_sqlite_recover(db, new) if method in ("auto", "sqlite")
                           else (None, ""))
            if tables is not None:
                report["method"] = "sqlite .recover"
            elif method == "sqlite":
                raise StoreError(why, db)
            else:
                tables = _salvage(db, new)
                report["method"] = "salvage" + (f" ({why})" if why else "")
            report["tables"] = tables
        # Open it the normal way: migrates an older schema, checks it.
        LabelStore(new, create=False).close()
        if report["tables"] and not any(t.get("rows", 0) for t in report["tables"].values()):
            backups = sorted((root / "backups").glob("labels-*.sqlite"))
            raise StoreError("nothing could be salvaged from the damaged database (0 rows in "
                             "every table); it was left as it is. "
                             + (f"Restore the newest backup ({backups[-1].name}) with "
                                "`workspace recover --from-backup`" if backups else
                                "No backup exists: `workspace recover --empty` starts afresh "
                                "(the damaged file is kept)"), db)
        if db.exists():
            kept = root / f"labels.sqlite.{'replaced' if healthy else 'damaged'}-{stamp}"
            os.replace(db, kept)
            for suffix in ("-wal", "-shm"):
                side = Path(f"{db}{suffix}")
                if side.exists():
                    os.replace(side, Path(f"{kept}{suffix}"))
            report["kept_damaged_file"] = str(kept)
        os.replace(new, db)
    finally:
        # the temp database's own lock file too (opening it to check made one; review: a
        # `..labels.sqlite.recovering-PID.inuse` was left per recovery)
        for p in (new, Path(f"{new}-wal"), Path(f"{new}-shm"), in_use_path(new)):
            p.unlink(missing_ok=True)
        if lock is not None:
            os.close(lock)
    report["check"] = check_store(db)
    report["schema_version"] = SCHEMA_VERSION
    return report

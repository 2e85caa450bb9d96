"""SQLite schema of the label store, with numbered migrations.

Version 1 is the first schema; version 2 stores a track set as chunks of crumbs (so the
auto-labeller can write crumbs as it goes and keep only a window of them in memory) and marks
a set complete once every chunk is in. Version 3 stages a run's masks and waypoints beside the
labels they replace (a relabel switches over in one transaction, so an interrupted one loses
nothing) and stores undo history as JSON data instead of pickles (a shared workspace must not
be able to run code); the conversion of old history is `POST_MIGRATIONS[3]` in the label
store. Tables are rebuilt with foreign keys off (SQLite's documented procedure) and checked
after. A database from a newer release (higher version) is refused, never modified.
"""

from __future__ import annotations

SCHEMA_VERSION = 3

MIGRATIONS: dict[int, str] = {
    1: """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);

CREATE TABLE recordings (
    id INTEGER PRIMARY KEY,
    fingerprint TEXT NOT NULL UNIQUE,
    path TEXT NOT NULL,
    name TEXT NOT NULL,
    format TEXT NOT NULL,
    frames INTEGER NOT NULL,
    duration_s REAL NOT NULL,
    fps REAL NOT NULL,
    width INTEGER NOT NULL,
    height INTEGER NOT NULL,
    has_poses INTEGER NOT NULL,
    info_json TEXT NOT NULL,
    added_at REAL NOT NULL
);

CREATE TABLE track_sets (
    id INTEGER PRIMARY KEY,
    recording_id INTEGER NOT NULL REFERENCES recordings(id) ON DELETE CASCADE,
    tracker TEXT NOT NULL,
    params_json TEXT NOT NULL,
    data BLOB NOT NULL,            -- npz: tracks T x N x 2, visibility T x N, seed_frame N, side N
    disabled BLOB,                 -- npy bool N: crumbs a person deleted
    created_at REAL NOT NULL
);
CREATE INDEX track_sets_by_recording ON track_sets(recording_id);

CREATE TABLE masks (
    recording_id INTEGER NOT NULL REFERENCES recordings(id) ON DELETE CASCADE,
    frame INTEGER NOT NULL,
    provenance TEXT NOT NULL CHECK (provenance IN ('auto', 'edited', 'predicted', 'ground_truth')),
    png BLOB NOT NULL,
    quality_json TEXT NOT NULL DEFAULT '{}',
    success INTEGER NOT NULL DEFAULT 1,
    keyframe INTEGER NOT NULL DEFAULT 0,
    updated_at REAL NOT NULL,
    PRIMARY KEY (recording_id, frame, provenance)
);

CREATE TABLE captions (
    id INTEGER PRIMARY KEY,
    recording_id INTEGER NOT NULL REFERENCES recordings(id) ON DELETE CASCADE,
    frame_start INTEGER NOT NULL,
    frame_end INTEGER NOT NULL,
    text TEXT NOT NULL,
    kind TEXT NOT NULL CHECK (kind IN ('seed', 'augmented', 'human')),
    task_type TEXT,
    author TEXT NOT NULL,
    created_at REAL NOT NULL,
    edited_at REAL NOT NULL,
    deleted INTEGER NOT NULL DEFAULT 0,
    CHECK (frame_end >= frame_start)
);
CREATE INDEX captions_by_recording ON captions(recording_id, frame_start);

CREATE TABLE waypoints (
    recording_id INTEGER NOT NULL REFERENCES recordings(id) ON DELETE CASCADE,
    frame INTEGER NOT NULL,
    source TEXT NOT NULL,
    data BLOB NOT NULL,            -- float32 8 x 3, robot frame, metres
    complete INTEGER NOT NULL,     -- 0 where the remaining path was shorter than 8 spacings
    PRIMARY KEY (recording_id, frame, source)
);

CREATE TABLE reviews (
    id INTEGER PRIMARY KEY,
    recording_id INTEGER NOT NULL REFERENCES recordings(id) ON DELETE CASCADE,
    frame_start INTEGER NOT NULL,
    frame_end INTEGER NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('unreviewed', 'accepted', 'rejected')),
    note TEXT NOT NULL DEFAULT '',
    author TEXT NOT NULL,
    created_at REAL NOT NULL,
    CHECK (frame_end >= frame_start)
);
CREATE INDEX reviews_by_recording ON reviews(recording_id, frame_start);

CREATE TABLE history (
    id INTEGER PRIMARY KEY,
    recording_id INTEGER NOT NULL REFERENCES recordings(id) ON DELETE CASCADE,
    action TEXT NOT NULL,
    changes BLOB NOT NULL,         -- v1-2: pickled; v3: JSON [[table, key, before, after]]
    author TEXT NOT NULL,
    created_at REAL NOT NULL,
    undone INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX history_by_recording ON history(recording_id, id);
""",
    2: """
ALTER TABLE track_sets ADD COLUMN complete INTEGER NOT NULL DEFAULT 1;

CREATE TABLE track_chunks (
    track_set_id INTEGER NOT NULL REFERENCES track_sets(id) ON DELETE CASCADE,
    first_crumb INTEGER NOT NULL,  -- index of the chunk's first crumb in the whole set
    data BLOB NOT NULL,            -- npz: tracks n x horizon x 2, visibility, seed_frame, side
    PRIMARY KEY (track_set_id, first_crumb)
);
""",
    3: """
-- A recording is a file and the camera chosen in it (`camera`: the image topic asked for, ''
-- for the auto-detected one), so both cameras of a two-camera log can be labelled. The topics
-- chosen are kept (`topics_json`) and honoured whenever the workspace opens the file.
CREATE TABLE recordings_v3 (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    fingerprint TEXT NOT NULL,
    camera TEXT NOT NULL DEFAULT '',
    path TEXT NOT NULL,
    name TEXT NOT NULL,
    format TEXT NOT NULL,
    frames INTEGER NOT NULL,
    duration_s REAL NOT NULL,
    fps REAL NOT NULL,
    width INTEGER NOT NULL,
    height INTEGER NOT NULL,
    has_poses INTEGER NOT NULL,
    info_json TEXT NOT NULL,
    topics_json TEXT NOT NULL DEFAULT '{}',
    geometry_json TEXT NOT NULL DEFAULT '{}',
    added_at REAL NOT NULL,
    UNIQUE (fingerprint, camera)
);
INSERT INTO recordings_v3(id, fingerprint, path, name, format, frames, duration_s, fps, width,
    height, has_poses, info_json, added_at) SELECT id, fingerprint, path, name, format, frames,
    duration_s, fps, width, height, has_poses, info_json, added_at FROM recordings;
DROP TABLE recordings;
ALTER TABLE recordings_v3 RENAME TO recordings;

-- A run of the labeller owns its track set while it runs (`owner` host:pid, `heartbeat` time):
-- another run of the same recording waits for it or refuses, and never drops a live one. Ids
-- are never reused, so two runs can never write under one id.
CREATE TABLE track_sets_v3 (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    recording_id INTEGER NOT NULL REFERENCES recordings(id) ON DELETE CASCADE,
    tracker TEXT NOT NULL,
    params_json TEXT NOT NULL,
    data BLOB NOT NULL,
    disabled BLOB,
    created_at REAL NOT NULL,
    complete INTEGER NOT NULL DEFAULT 1,
    owner TEXT NOT NULL DEFAULT '',
    heartbeat REAL NOT NULL DEFAULT 0
);
INSERT INTO track_sets_v3(id, recording_id, tracker, params_json, data, disabled, created_at,
    complete) SELECT id, recording_id, tracker, params_json, data, disabled, created_at, complete
    FROM track_sets;
DROP TABLE track_sets;
ALTER TABLE track_sets_v3 RENAME TO track_sets;
CREATE INDEX track_sets_by_recording ON track_sets(recording_id);

CREATE TABLE masks_v3 (
    recording_id INTEGER NOT NULL REFERENCES recordings(id) ON DELETE CASCADE,
    frame INTEGER NOT NULL,
    provenance TEXT NOT NULL
        CHECK (provenance IN ('auto', 'edited', 'propagated', 'predicted', 'ground_truth')),
    png BLOB NOT NULL,
    quality_json TEXT NOT NULL DEFAULT '{}',
    success INTEGER NOT NULL DEFAULT 1,
    keyframe INTEGER NOT NULL DEFAULT 0,
    updated_at REAL NOT NULL,
    PRIMARY KEY (recording_id, frame, provenance)
);
INSERT INTO masks_v3 SELECT recording_id, frame, provenance, png, quality_json, success, keyframe,
    updated_at FROM masks;
DROP TABLE masks;
ALTER TABLE masks_v3 RENAME TO masks;

-- Ids of rows that undo entries name are never reused (AUTOINCREMENT): with reuse, undoing
-- on one recording could overwrite or delete a row another recording reused the id for.
CREATE TABLE captions_v3 (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    recording_id INTEGER NOT NULL REFERENCES recordings(id) ON DELETE CASCADE,
    frame_start INTEGER NOT NULL,
    frame_end INTEGER NOT NULL,
    text TEXT NOT NULL,
    kind TEXT NOT NULL CHECK (kind IN ('seed', 'augmented', 'human')),
    task_type TEXT,
    author TEXT NOT NULL,
    created_at REAL NOT NULL,
    edited_at REAL NOT NULL,
    deleted INTEGER NOT NULL DEFAULT 0,
    CHECK (frame_end >= frame_start)
);
INSERT INTO captions_v3 SELECT id, recording_id, frame_start, frame_end, text, kind, task_type,
    author, created_at, edited_at, deleted FROM captions;
DROP TABLE captions;
ALTER TABLE captions_v3 RENAME TO captions;
CREATE INDEX captions_by_recording ON captions(recording_id, frame_start);

CREATE TABLE reviews_v3 (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    recording_id INTEGER NOT NULL REFERENCES recordings(id) ON DELETE CASCADE,
    frame_start INTEGER NOT NULL,
    frame_end INTEGER NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('unreviewed', 'accepted', 'rejected')),
    note TEXT NOT NULL DEFAULT '',
    author TEXT NOT NULL,
    created_at REAL NOT NULL,
    CHECK (frame_end >= frame_start)
);
INSERT INTO reviews_v3 SELECT id, recording_id, frame_start, frame_end, status, note, author,
    created_at FROM reviews;
DROP TABLE reviews;
ALTER TABLE reviews_v3 RENAME TO reviews;
CREATE INDEX reviews_by_recording ON reviews(recording_id, frame_start);

CREATE TABLE planner_runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    recording_id INTEGER NOT NULL REFERENCES recordings(id) ON DELETE CASCADE,
    frame INTEGER NOT NULL,
    instruction TEXT NOT NULL,
    settings_json TEXT NOT NULL,   -- steps, guidance, ensemble, seed, model folders
    mask BLOB NOT NULL,            -- PNG
    likelihood BLOB NOT NULL,      -- 16-bit PNG, likelihood x 65535
    waypoints BLOB,                -- float32 count x 3, robot frame, metres
    ms REAL NOT NULL,
    author TEXT NOT NULL,
    created_at REAL NOT NULL
);
CREATE INDEX planner_runs_by_frame ON planner_runs(recording_id, frame);

CREATE TABLE staged_masks (
    track_set_id INTEGER NOT NULL REFERENCES track_sets(id) ON DELETE CASCADE,
    frame INTEGER NOT NULL,
    provenance TEXT NOT NULL CHECK (provenance IN ('auto', 'ground_truth')),
    png BLOB NOT NULL,
    quality_json TEXT NOT NULL DEFAULT '{}',
    success INTEGER NOT NULL DEFAULT 1,
    PRIMARY KEY (track_set_id, frame, provenance)
);

CREATE TABLE staged_waypoints (
    track_set_id INTEGER NOT NULL REFERENCES track_sets(id) ON DELETE CASCADE,
    frame INTEGER NOT NULL,
    source TEXT NOT NULL,
    data BLOB NOT NULL,
    complete INTEGER NOT NULL,
    PRIMARY KEY (track_set_id, frame, source)
);
""",
}

"""A content digest of a workspace's labels, to tell whether two runs wrote the same labels
(serial against Ray, before against after a refactor) whatever their row ids or write order."""

from __future__ import annotations

import hashlib

import numpy as np


def label_digest(store) -> dict[str, dict[str, str]]:
    """{recording name: {"crumbs", "masks", "waypoints", "captions": sha256}} over the current
    (complete) labels of every recording. Caption variants are seeded by the recording's id
    in its workspace, so "captions" agree only between workspaces that registered the
    recordings in the same order."""
    out = {}
    for row in store.recordings():
        parts = {}
        h = hashlib.sha256()
        ts = store.latest_track_set(row.id)
        if ts is not None:
            c = ts.crumbs
            for a in (c.tracks, c.visibility, c.seed_frame, c.side, c.disabled):
                h.update(np.ascontiguousarray(a).tobytes())
        parts["crumbs"] = h.hexdigest()
        h = hashlib.sha256()
        for r in store.read("SELECT frame, provenance, png, quality_json, success FROM masks "
                            "WHERE recording_id = ? ORDER BY provenance, frame", (row.id,)):
            h.update(f"{r['frame']}|{r['provenance']}|{r['success']}|{r['quality_json']}"
                     .encode())
            h.update(r["png"])
        parts["masks"] = h.hexdigest()
        h = hashlib.sha256()
        for r in store.read("SELECT * FROM waypoints WHERE recording_id = ? ORDER BY source, "
                            "frame", (row.id,)):
            h.update(repr([r[k] for k in r.keys()
                           if k not in ("updated_at", "recording_id")]).encode())
        parts["waypoints"] = h.hexdigest()
        h = hashlib.sha256()
        for c in sorted(store.captions(row.id), key=lambda c: (c.kind, c.text)):
            h.update(f"{c.kind}|{c.text}|{c.frame_start}|{c.frame_end}".encode())
        parts["captions"] = h.hexdigest()
        out[row.name] = parts
    return out

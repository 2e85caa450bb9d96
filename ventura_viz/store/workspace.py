"""A workspace is a folder: `labels.sqlite`, `exports/`, `rerun/`, `models/`, `workspace.json`."""

from __future__ import annotations

import json
import time
from pathlib import Path

from ventura_viz import __version__
from ventura_viz.errors import VenturaError, check_no_file_in_the_way
from ventura_viz.store.label_store import LabelStore, StoreError

MARKER = "workspace.json"
DB_NAME = "labels.sqlite"


class Workspace:
    """Open a workspace folder, creating a new one where the folder is empty or absent.

    A folder that has a `workspace.json` but lost its `labels.sqlite` is an error, not a fresh
    start: silently creating an empty database there would hide lost labels.
    """

    def __init__(self, root: str | Path, *, create: bool = True, author: str = "user"):
        self.root = Path(root)
        marker = self.root / MARKER
        db = self.root / DB_NAME
        if self.root.exists() and not self.root.is_dir():
            raise VenturaError("workspace must be a folder", self.root)
        check_no_file_in_the_way(self.root)
        if marker.exists():
            if not db.exists():
                raise StoreError("workspace has no labels.sqlite (moved or deleted?); nothing "
                                 "was created", db)
        elif self.root.exists() and any(self.root.iterdir()) and not db.exists():
            raise StoreError("folder is not a ventura-viz workspace (no workspace.json) and is "
                             "not empty", self.root)
        elif not create:
            raise StoreError("no workspace here", self.root)
        for sub in ("exports", "rerun", "models"):
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        self.store = LabelStore(db, create=True, author=author, expect_labels=marker.exists())
        if not marker.exists():
            tmp = marker.with_suffix(".json.partial")
            tmp.write_text(json.dumps({"created_by": f"ventura-viz {__version__}",
                                       "created_at": time.time()}))
            tmp.replace(marker)

    @property
    def exports_dir(self) -> Path:
        return self.root / "exports"

    @property
    def rerun_dir(self) -> Path:
        return self.root / "rerun"

    @property
    def models_dir(self) -> Path:
        return self.root / "models"

    @property
    def backups_dir(self) -> Path:
        return self.root / "backups"

    @property
    def db_path(self) -> Path:
        return self.root / DB_NAME

    def inside(self, relative: str | Path, base: Path | None = None) -> Path:
        """Resolve a user-typed path, refusing anything that escapes the workspace."""
        base = (base or self.root).resolve()
        target = (base / Path(relative)).resolve()
        if target != base and base not in target.parents:
            raise VenturaError(f"path {str(relative)!r} leaves the workspace")
        return target

    def open_recording(self, recording_id: int):
        """The recording's file, opened with the topics chosen for it."""
        from ventura_viz.io import open_recording

        path = self.store.resolve_path(recording_id)
        return open_recording(path, **self.store.topics(recording_id))

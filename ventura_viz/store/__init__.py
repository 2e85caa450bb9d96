"""Workspace and label store (SQLite), curated dataset export."""

from ventura_viz.store.label_store import (
    Caption,
    LabelStore,
    RecordingRow,
    StoreError,
    TrackSet,
    decode_mask,
    encode_mask,
)
from ventura_viz.store.workspace import Workspace

__all__ = ["Caption", "LabelStore", "RecordingRow", "StoreError", "TrackSet", "Workspace",
           "decode_mask", "encode_mask"]

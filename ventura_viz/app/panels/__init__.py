"""App panels. Each builds its widgets in the tab it is given and reacts to the session.

A panel sees its tab's session through `SessionView` (and the server's shared services through
`AppServices`): that is all a panel may use, so a new panel needs no edit of the session.
"""

from __future__ import annotations

from typing import Any, Callable, Protocol

import numpy as np


class AppServices(Protocol):
    """What the server shares between tabs."""

    jobs: list
    caption_endpoint: Any
    host: str                                       # the address the app serves on

    def planner(self) -> Any: ...                    # the planning system, loaded once
    def planner_default_guidance(self) -> float: ...
    def log_plan_run(self, row, rec, frame: int, run: dict, mount) -> int: ...
    def rerun_viewer(self) -> Any: ...


class SessionView(Protocol):
    """One tab's state, as panels see it."""

    app: AppServices
    ws: Any                   # the Workspace
    store: Any                # its LabelStore
    row: Any                  # the open recording's RecordingRow, or None
    rec: Any                  # its Recording, or None
    frame: int
    mask_table: dict          # provenance -> {frame: {success, keyframe, quality}}
    status: np.ndarray        # review status per frame
    crumbs: Any               # BandedTracks of the latest track set, or None
    track_set: Any
    mount: Any                # CameraMount
    layers: Any               # render.Layers
    edit: Any                 # EditState
    selected_run: dict
    closed: bool

    @property
    def size(self) -> tuple[int, int]: ...
    def open_recording(self, recording_id: int) -> None: ...
    def show_frame(self, index: int) -> None: ...
    def redraw(self) -> None: ...
    def store_changed(self) -> None: ...
    def label_mask(self, f: int) -> np.ndarray: ...
    def runs_at(self, f: int) -> list[dict]: ...
    def shown_run(self, f: int) -> dict | None: ...
    def reset_view(self) -> None: ...
    def pixel_from_ray(self, origin, direction) -> tuple[float, float] | None: ...
    def pixel_from_screen(self, sx: float, sy: float) -> tuple[float, float] | None: ...
    def notify(self, title: str, body: str, *, error: bool = False) -> None: ...
    def guarded(self, fn: Callable) -> Callable: ...


class Panel:
    def __init__(self, session: SessionView, gui):
        self.s, self.gui = session, gui

    def on_recording(self) -> None:
        """A recording was opened."""

    def on_frame(self) -> None:
        """The frame changed, or the store did."""


def set_if_changed(handle, value, attr: str = "value") -> None:
    """Assign a widget property only when it changes: every assignment is a message to the
    browser and a re-render there, which is what scrubbing latency is made of."""
    if getattr(handle, attr) != value:
        setattr(handle, attr, value)


def escape_markdown(text: str) -> str:
    """Text shown inside markdown must stay text: escape markup and HTML."""
    out = str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    for ch in "\\`*_{}[]()#+-.!|~":
        out = out.replace(ch, "\\" + ch)
    return out

"""Errors for expected mistakes (bad files, wrong flags). The CLI prints them on one line, exit 2."""

from __future__ import annotations

from pathlib import Path


class VenturaError(Exception):
    """A user-facing error: the message names the file and what is wrong."""

    def __init__(self, message: str, path: str | Path | None = None):
        self.path = Path(path) if path is not None else None
        super().__init__(f"{path}: {message}" if path is not None else message)


class RecordingError(VenturaError):
    """A recording cannot be opened or read."""


class FrameDecodeError(RecordingError):
    """One frame's bytes could not be decoded into an image."""

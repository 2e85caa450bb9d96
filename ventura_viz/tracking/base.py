"""Tracker interface."""

from __future__ import annotations

import abc

import numpy as np

from ventura_viz.errors import VenturaError


class TrackerError(VenturaError):
    """A tracker cannot run (missing weights, bad input)."""


class Tracker(abc.ABC):
    name: str = "tracker"
    #: Geometric trackers need the frames' poses and camera; image trackers need pixels only.
    needs_geometry: bool = False

    @abc.abstractmethod
    def track(self, video: np.ndarray, queries: np.ndarray, **context) -> tuple[np.ndarray,
                                                                                 np.ndarray]:
        """Track `queries` (N, 3: t, x, y) through `video` (T, H, W, 3) uint8.

        Returns tracks (T, N, 2) float32 and visibility (T, N) bool.
        """

    def params(self) -> dict:
        return {}


def check_inputs(video: np.ndarray, queries: np.ndarray) -> None:
    if video.ndim != 4 or video.shape[-1] != 3 or video.dtype != np.uint8:
        raise TrackerError(f"video must be T x H x W x 3 uint8, got {video.shape} {video.dtype}")
    if queries.ndim != 2 or queries.shape[1] != 3:
        raise TrackerError(f"queries must be N x 3 (t, x, y), got {queries.shape}")
    if len(queries) and (queries[:, 0].min() < 0 or queries[:, 0].max() >= len(video)):
        raise TrackerError("query times must lie inside the video")

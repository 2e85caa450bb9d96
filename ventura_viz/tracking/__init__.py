"""Point trackers behind one interface.

`tracker.track(video, queries)`: video (T, H, W, 3) uint8 RGB, queries (N, 3) float as
(t, x, y) in pixels -> tracks (T, N, 2) float32 pixel positions and visibility (T, N) bool.
A point is reported only from its query frame on; before it, visibility is False.
"""

from __future__ import annotations

from ventura_viz.tracking.base import Tracker, TrackerError
from ventura_viz.tracking.lk import LKTracker
from ventura_viz.vocab import TRACKERS



def make_tracker(name: str, **kwargs) -> Tracker:
    """Build a tracker by name (`ground`, `lk`, `cotracker3`, `geometric`)."""
    if name == "lk":
        return LKTracker(**kwargs)
    if name == "cotracker3":
        from ventura_viz.tracking.cotracker import CoTracker3

        return CoTracker3(**kwargs)
    if name == "ground":
        from ventura_viz.tracking.ground import GroundHomographyTracker

        return GroundHomographyTracker(**kwargs)
    if name == "geometric":
        from ventura_viz.tracking.geometric import GeometricTracker

        return GeometricTracker(**kwargs)
    raise TrackerError(f"unknown tracker {name!r}; choose one of {', '.join(TRACKERS)}")


__all__ = ["Tracker", "TrackerError", "LKTracker", "make_tracker", "TRACKERS"]

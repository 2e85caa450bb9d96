"""Breadcrumb tracking streamed window by window: the chunks handed over equal the whole set,
and what is held at any time does not grow with the recording's length."""

from __future__ import annotations

import numpy as np

from ventura_viz.geometry import CameraMount
from ventura_viz.io import open_recording
from ventura_viz.labels.breadcrumbs import FootprintRegion, concat_tracks, track_breadcrumbs
from ventura_viz.tracking import make_tracker


def _run(rec, **kw):
    return track_breadcrumbs(rec, make_tracker("geometric"), FootprintRegion(rows=3),
                             interval_s=0.25, horizon=12, window_seeds_frames=8,
                             mount=CameraMount.for_recording(rec), **kw)


def test_streamed_chunks_equal_the_whole_set(make_ros2_mcap):
    rec = open_recording(make_ros2_mcap(n=60))
    whole = _run(rec)
    chunks = []
    assert _run(rec, on_chunk=lambda first, c: chunks.append((first, c))) is None
    chunks.sort(key=lambda item: item[0])
    firsts = [f for f, _ in chunks]
    sizes = [len(c.seed_frame) for _, c in chunks]
    assert firsts == list(np.cumsum([0] + sizes[:-1]))  # contiguous, no crumb lost or doubled
    joined = concat_tracks([c for _, c in chunks], 12)
    for key in ("tracks", "visibility", "seed_frame", "side"):
        np.testing.assert_array_equal(getattr(joined, key), getattr(whole, key))
    assert whole.visibility.any()


def test_live_crumbs_do_not_grow_with_length(make_ros2_mcap):
    def peak(n):
        rec = open_recording(make_ros2_mcap(name=f"r{n}.mcap", n=n))
        held = []
        _run(rec, on_chunk=lambda first, c: None,
             on_window=lambda a, b, live: held.append(len(live.seed_frame)))
        return max(held)

    short, long = peak(40), peak(160)
    assert long == short  # one window plus those within the horizon, whatever the length


def test_window_sees_every_crumb_its_frames_need(make_ros2_mcap):
    """Each frame's crumbs in the live view are exactly those of the whole set."""
    rec = open_recording(make_ros2_mcap(n=60))
    whole = _run(rec)
    seen = {}

    def check(a, b, live):
        for f in range(a, b):
            idx, pos = live.at_frame(f)
            seen[f] = (live.seed_frame[idx], pos)

    _run(rec, on_chunk=lambda first, c: None, on_window=check)
    for f, (seeds, pos) in seen.items():
        idx, want = whole.at_frame(f)
        np.testing.assert_array_equal(seeds, whole.seed_frame[idx])
        np.testing.assert_array_equal(pos, want)

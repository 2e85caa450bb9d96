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


def test_failure_reason_names_the_rail_and_the_drops():
    from ventura_viz.labels.breadcrumbs import LEFT, RIGHT
    from ventura_viz.labels.masks import fit_path_mask

    # the right rail was seen at 7 drop times, the left one at 1
    pts = np.array([[100 + i, 200 - 10 * i] for i in range(7)] + [[60, 200]], np.float32)
    drops = np.array(list(range(10, 17)) + [10])
    sides = np.array([RIGHT] * 7 + [LEFT], np.int8)
    _, quality, ok = fit_path_mask(pts, drops, sides, (320, 240))
    assert not ok
    assert quality["reason"] == ("too little future on the left rail: visible crumb drops left "
                                 "rail 1, right rail 7 (need 3 per rail)")
    assert (quality["drops_left"], quality["drops_right"]) == (1, 7)


def test_no_crumb_is_ever_seen_above_the_horizon(tmp_path):
    """A camera rolled and pitched over a drive: whatever a tracker reports, no visible crumb
    lies above the ground's horizon line."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "geometry"))
    import ground_scene

    from ventura_viz.labels.breadcrumbs import above_horizon

    mount = CameraMount(height_m=0.6, pitch_deg=4.0, roll_deg=3.0)
    video, poses, intr = ground_scene.scene(mount, n=40, speed=0.15)
    rec = open_recording(ground_scene.write_mcap(tmp_path / "d.mcap", video, poses, intr))
    for tracker in ("lk", "ground"):
        crumbs = track_breadcrumbs(rec, make_tracker(tracker), FootprintRegion(rows=4),
                                   horizon=40, window_seeds_frames=20, mount=mount)
        seen = crumbs.tracks[crumbs.visibility]
        assert len(seen) > 100
        assert not above_horizon(seen, intr, mount).any()
        # and far crumbs do get close to it: the check is not vacuous
        hz = np.array([mount.horizon_v(intr, u) for u in seen[:, 0]])
        assert (seen[:, 1] - hz).min() < 25

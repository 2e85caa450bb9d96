"""The real CoTracker3 architecture (the official code in ../shared/vendor/co-tracker, without
weights: random initialisation) through the tracker's local-repo path: windowing, query
conversion and memory on a 24-frame clip. Its tracks are meaningless; what is tested is that
the plumbing around the real model holds. Skipped where the vendored code is absent."""

from __future__ import annotations

import resource
from pathlib import Path

import numpy as np
import pytest

from ventura_viz.tracking.base import TrackerError
from ventura_viz.tracking.cotracker import CoTracker3, windows

VENDOR = Path(__file__).resolve().parents[3] / "shared" / "vendor" / "co-tracker"
pytestmark = pytest.mark.skipif(not (VENDOR / "hubconf.py").exists(),
                                reason=f"no CoTracker code at {VENDOR}")


@pytest.mark.slow   # about a minute and 2 GB: `make test-slow` runs it
def test_real_architecture_in_windows_on_a_24_frame_clip(episodes_dir):
    from ventura_viz.io import open_recording
    from ventura_viz.tracking import make_tracker

    rec = open_recording(sorted(episodes_dir.glob("*.mcap"))[0])
    video = np.stack([rec.frame(i) for i in range(24)])
    rng = np.random.default_rng(0)
    starts = np.repeat([0, 5, 12, 20], 10)   # query frames: the first, inside, last window
    queries = np.c_[starts, rng.uniform(10, 110, (40, 2))].astype(np.float32)
    tracker = make_tracker("cotracker3", repo=VENDOR, random_weights=True, window=16, step=8)
    assert windows(24, 16, 8) == [(0, 16), (8, 24)]
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    tracks, vis = tracker.track(video, queries)
    grew = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - before
    assert type(tracker._model).__name__ == "CoTrackerPredictor"   # the official model class
    assert tracks.shape == (24, 40, 2) and tracks.dtype == np.float32
    assert vis.shape == (24, 40) and vis.dtype == bool
    assert np.isfinite(tracks).all()
    for n, t0 in enumerate(starts):
        assert vis[t0, n]                        # seen where it was queried
        assert not vis[:t0, n].any()             # never before its query frame (forward only)
        assert not tracks[:t0, n].any()
    assert tracker.params()["random_weights"] is True
    assert grew < 4000, f"CoTracker3 on 24 frames grew the process by {grew:.0f} MB"


def test_random_weights_need_a_local_clone_and_no_checkpoint(tmp_path):
    with pytest.raises(TrackerError, match="local clone"):
        CoTracker3(random_weights=True)._load()
    ckpt = tmp_path / "x.pth"
    ckpt.write_bytes(b"")
    with pytest.raises(TrackerError, match="exclude each other"):
        CoTracker3(repo=VENDOR, checkpoint=ckpt, random_weights=True)._load()

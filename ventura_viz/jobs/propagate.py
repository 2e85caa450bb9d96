"""The propagation job: after a keyframe's mask is fixed by hand, carry it to the failed frames
around it (`labels.propagate`) and store the result as `propagated` masks, one undo entry.

The tracker is the recording's own (the one its crumbs were tracked with), with its camera
model and mount, so propagated masks move like the crumbs do."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ventura_viz.labels.propagate import MAX_SPAN, Segment, plan_segments, propagate_segment


@dataclass
class PropagationResult:
    keyframe: int
    segments: list[Segment] = field(default_factory=list)
    frames: int = 0
    methods: dict = field(default_factory=dict)   # how the masks were carried: counts

    def describe(self) -> str:
        if not self.segments:
            return (f"nothing to carry frame {self.keyframe}'s mask to: the next frame's auto "
                    "label is good or is a keyframe")
        parts = []
        for s in self.segments:
            how = (f"between keyframes {s.start} and {s.end}" if s.start is not None and
                   s.end is not None else f"from keyframe {s.start if s.start is not None else s.end}")
            parts.append(f"frames {s.first}-{s.last} {how}")
        return f"carried to {self.frames} frame(s): " + "; ".join(parts)


def propagate_keyframe(ws, recording_id: int, keyframe: int, *, rec=None, mount=None,
                       tracker: str | None = None, max_span: int = MAX_SPAN,
                       progress: Callable[[int, int], None] | None = None
                       ) -> PropagationResult:
    """Carry the edited mask of `keyframe` to its segments and store them (one undo entry)."""
    from ventura_viz.labels.breadcrumbs import _frame_or_previous
    from ventura_viz.tracking import make_tracker
    from ventura_viz.tracking.ground import plane_homography

    store = ws.store
    row = store.recording(recording_id)
    rec = rec if rec is not None else ws.open_recording(recording_id)
    if mount is None:
        from ventura_viz.geometry import CameraMount
        from ventura_viz.geometry.robot import stored_mount

        mount = stored_mount(row.geometry) or CameraMount.for_recording(rec)
    table = store.mask_table(recording_id)
    keyframes = set(table["edited"])
    result = PropagationResult(keyframe)
    if keyframe not in keyframes:
        return result
    failed = {f for f, m in table["auto"].items() if not m["success"]}
    failed |= set(range(row.frames)) - set(table["auto"])    # no auto label at all
    segments = plan_segments(keyframe, row.frames, failed=failed, keyframes=keyframes,
                             max_span=max_span)
    result.segments = segments
    if not segments:
        return result
    ts = store.latest_track_set(recording_id)
    name = tracker or (ts.tracker if ts is not None else "ground")
    trk = make_tracker(name)
    keys = {k for s in segments for k in (s.start, s.end) if k is not None}
    key_masks = {k: store.get_mask(recording_id, k, "edited")[0] for k in keys}
    last = [None]

    def frame_at(f: int) -> np.ndarray:
        last[0] = _frame_or_previous(rec, f, last[0])
        return last[0]

    def context_for(frames: list[int]) -> dict | None:
        if not trk.needs_geometry:
            return None
        return {"poses": None if rec.poses is None else rec.poses[frames],
                "intrinsics": rec.intrinsics, "mount": mount, "frame_ids": frames}

    def odometry_for(frames: list[int]):
        if rec.poses is None or rec.intrinsics is None:
            return None
        cams = rec.poses[frames] @ mount.robot_from_camera()
        K = rec.intrinsics.K
        return lambda i: plane_homography(cams[0], cams[i], K)

    masks: dict[int, tuple[np.ndarray, dict]] = {}
    total = sum(len(s.frames) for s in segments)
    for s in segments:
        got = propagate_segment(s, key_masks, frame_at, trk, context_for=context_for,
                                odometry_for=odometry_for)
        masks.update(got)
        if progress is not None:
            progress(len(masks), total)
    for _, q in masks.values():
        m = q["method"]
        result.methods[m] = result.methods.get(m, 0) + 1
    clear = [f for s in segments for f in s.frames]
    # frames this keyframe carried to before, now covered by nobody, lose that mask too
    clear += [f for f in store.propagated_from(recording_id, keyframe) if f not in masks]
    first, lastf = min(masks), max(masks)
    store.put_propagated(recording_id, masks, clear=clear,
                         action=f"propagate frame {keyframe} to {first}-{lastf}")
    result.frames = len(masks)
    return result

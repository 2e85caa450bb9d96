"""Hand corrections of the crumbs: delete the bad ones and refit the frames that saw them.

The refit uses the mask settings the track set was made with (recorded in its parameters), so a
frame refit after a deletion is what the labeller would have made without those crumbs. The
deletion and its refits are one undoable action in the store.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from ventura_viz.errors import VenturaError
from ventura_viz.labels.masks import MaskFitConfig, fit_path_mask


def mask_config_of(params: dict) -> MaskFitConfig:
    """The MaskFitConfig recorded in a track set's parameters (defaults for missing keys)."""
    recorded = params.get("mask") or {}
    known = {f.name for f in fields(MaskFitConfig)}
    return MaskFitConfig(**{k: v for k, v in recorded.items() if k in known})


def crumbs_in_rect(crumbs, frame: int, rect: tuple[float, float, float, float]) -> np.ndarray:
    """Indices of the crumbs visible at `frame` (enabled, dropped later) inside the pixel
    rectangle (x0, y0, x1, y1), corners in any order."""
    x0, y0, x1, y1 = rect
    idx, pos = crumbs.at_frame(frame)
    inside = ((pos[:, 0] >= min(x0, x1)) & (pos[:, 0] <= max(x0, x1)) &
              (pos[:, 1] >= min(y0, y1)) & (pos[:, 1] <= max(y0, y1)))
    return idx[inside]


def frames_seeing(crumbs, indices: np.ndarray, n_frames: int) -> list[int]:
    """Frames whose masks the given crumbs take part in (dropped later, within the horizon)."""
    H = crumbs.horizon
    out: set[int] = set()
    for n in indices:
        s = int(crumbs.seed_frame[n])
        out.update(range(max(0, s - H + 1), min(s, n_frames)))
    return sorted(out)


def delete_crumbs(store, recording_id: int, frame: int,
                  rect: tuple[float, float, float, float]) -> dict:
    """Disable the crumbs visible in `rect` at `frame` and refit every frame they touched, as
    one undoable action. Returns {"deleted", "refit_frames", "frames"}.

    Raises:
        VenturaError: the recording has no crumbs, or the frame is out of range.
    """
    row = store.recording(recording_id)
    if not 0 <= frame < row.frames:
        raise VenturaError(f"frame {frame} is outside 0..{row.frames - 1}")
    ts = store.latest_track_set(recording_id)
    if ts is None:
        raise VenturaError(f"{row.name} has no breadcrumb tracks (auto-label it first)")
    crumbs = ts.crumbs
    hit = crumbs_in_rect(crumbs, frame, rect)
    if not len(hit):
        return {"deleted": 0, "refit_frames": 0, "frames": []}
    disabled = crumbs.disabled.copy()
    disabled[hit] = True
    crumbs.disabled = disabled
    cfg = mask_config_of(ts.params)
    frames = frames_seeing(crumbs, hit, row.frames)
    size = (row.width, row.height)
    masks = {}
    for f in frames:
        i, p = crumbs.at_frame(f)
        masks[f] = fit_path_mask(p, crumbs.seed_frame[i], crumbs.side[i], size, cfg)
    store.delete_crumbs_and_refit(recording_id, ts.id, disabled, masks)
    return {"deleted": int(len(hit)), "refit_frames": len(frames), "frames": frames}


def crumb_counts(store, recording_id: int, frame: int | None = None) -> dict:
    """{"crumbs", "enabled", "frames_with_crumbs"} of the recording (with `frame`: also
    "visible_at_frame", the enabled crumbs dropped later that frame sees)."""
    row = store.recording(recording_id)
    ts = store.latest_track_set(recording_id)
    if ts is None:
        out = {"crumbs": 0, "enabled": 0, "frames_with_crumbs": 0}
    else:
        c = ts.crumbs
        with_crumbs = sum(1 for f in range(row.frames) if len(c.at_frame(f)[0]))
        out = {"crumbs": int(len(c.seed_frame)), "enabled": int((~c.disabled).sum()),
               "frames_with_crumbs": with_crumbs}
        if frame is not None:
            out["visible_at_frame"] = int(len(c.at_frame(frame)[0]))
    if frame is not None and ts is None:
        out["visible_at_frame"] = 0
    return out

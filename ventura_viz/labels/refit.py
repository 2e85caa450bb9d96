"""Hand corrections of the crumbs: delete the bad ones and refit the frames that saw them.

The refit uses the mask settings the track set was made with (recorded in its parameters), so a
frame refit after a deletion is what the labeller would have made without those crumbs. The
store makes the deletion and its refits one undoable action
(`LabelStore.delete_crumbs_in_rect`).
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from ventura_viz.labels.masks import MaskFitConfig, fit_path_mask


def mask_config_of(params: dict) -> MaskFitConfig:
    """The MaskFitConfig recorded in a track set's parameters (defaults for missing keys)."""
    recorded = params.get("mask") or {}
    known = {f.name for f in fields(MaskFitConfig)}
    return MaskFitConfig(**{k: v for k, v in recorded.items() if k in known})


def ground_plane_of(params: dict):
    """The ground plane the track set's masks were fitted on (its recorded geometry and
    intrinsics), or None for sets made before geometry was recorded (fitted in pixels)."""
    from ventura_viz.geometry import GroundPlane
    from ventura_viz.geometry.robot import stored_mount
    from ventura_viz.io.recording import CameraIntrinsics

    mount, intr = stored_mount(params.get("geometry")), params.get("intrinsics")
    if mount is None or not intr or not params.get("ground_plane_fit", False):
        return None
    return GroundPlane(mount, CameraIntrinsics.from_dict(intr))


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


def refit_frames(crumbs, frames: list[int], size: tuple[int, int], cfg: MaskFitConfig,
                 ground=None, seed_ahead_m: float = 0.0
                 ) -> dict[int, tuple[np.ndarray, dict, bool]]:
    """{frame: (mask, quality, ok)} fitted from the enabled crumbs each frame sees."""
    out = {}
    for f in frames:
        i, p = crumbs.at_frame(f)
        out[f] = fit_path_mask(p, crumbs.seed_frame[i], crumbs.side[i], size, cfg, ground,
                               seed_ahead_m)
    return out


def crumb_counts(crumbs, n_frames: int, frame: int | None = None) -> dict:
    """{"crumbs", "enabled", "frames_with_crumbs"} of a track set (None: no crumbs); with
    `frame`, also "visible_at_frame": the enabled crumbs dropped later that this frame sees."""
    if crumbs is None:
        out = {"crumbs": 0, "enabled": 0, "frames_with_crumbs": 0}
    else:
        out = {"crumbs": int(len(crumbs.seed_frame)), "enabled": int((~crumbs.disabled).sum()),
               "frames_with_crumbs": sum(1 for f in range(n_frames)
                                         if len(crumbs.at_frame(f)[0]))}
    if frame is not None:
        out["visible_at_frame"] = 0 if crumbs is None else int(len(crumbs.at_frame(frame)[0]))
    return out

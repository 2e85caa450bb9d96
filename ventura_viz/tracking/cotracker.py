"""CoTracker3 (facebookresearch/co-tracker) as a tracking backend.

Licence: CoTracker3 code and weights are CC-BY-NC-4.0 (non-commercial use only).

Loaded through `torch.hub` (`facebookresearch/co-tracker`, `cotracker3_online` or
`cotracker3_offline`), or from a local clone (`repo=`) and checkpoint (`checkpoint=`). Long
clips go through the online model in sliding windows so GPU memory stays bounded. Nothing is
downloaded here without network: the loader then stops with instructions.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ventura_viz.tracking.base import Tracker, TrackerError, check_inputs

LICENCE = "CC-BY-NC-4.0 (non-commercial)"
HUB_REPO = "facebookresearch/co-tracker"
HOW_TO_GET = (
    "CoTracker3 weights are not available offline. Either allow torch.hub to download "
    f"'{HUB_REPO}' (needs network), or clone the repository and download a checkpoint "
    "(scaled_online.pth / scaled_offline.pth, ~100 MB), then pass --cotracker-repo DIR "
    "--cotracker-checkpoint FILE. Licence: " + LICENCE + ".")


def video_to_tensor(video: np.ndarray, device: str = "cpu"):
    """(T, H, W, 3) uint8 -> float tensor (1, T, 3, H, W) with values 0..255 (CoTracker's input)."""
    import torch

    return torch.from_numpy(np.ascontiguousarray(video)).permute(0, 3, 1, 2)[None].float().to(
        device)


def queries_to_tensor(queries: np.ndarray, device: str = "cpu"):
    """(N, 3) (t, x, y) pixels -> float tensor (1, N, 3)."""
    import torch

    return torch.from_numpy(np.asarray(queries, np.float32))[None].to(device)


def windows(num_frames: int, window: int, step: int) -> list[tuple[int, int]]:
    """Overlapping [start, end) windows covering `num_frames`; the last one ends at the end."""
    if num_frames <= window:
        return [(0, num_frames)]
    starts = list(range(0, num_frames - window + 1, step))
    if starts[-1] + window < num_frames:
        starts.append(num_frames - window)
    return [(s, s + window) for s in starts]


def track_in_windows(model_fn, video: np.ndarray, queries: np.ndarray, *, window: int,
                     step: int, device: str = "cpu") -> tuple[np.ndarray, np.ndarray]:
    """Run a (video tensor, queries tensor) -> (tracks, visibility) model window by window.

    Each point is handed to the first window that contains its query frame and then chained:
    the next window re-queries it at the last frame where the previous window saw it, so long
    clips cost memory of one window. Returns (T, N, 2) float32 tracks and (T, N) bool visibility.
    """
    T = len(video)
    N = len(queries)
    tracks = np.zeros((T, N, 2), np.float32)
    vis = np.zeros((T, N), bool)
    current = queries.astype(np.float32).copy()  # each point's latest (t, x, y) anchor
    for start, end in windows(T, window, step):
        active = np.nonzero((current[:, 0] >= start) & (current[:, 0] < end))[0]
        if not len(active):
            continue
        q = current[active].copy()
        q[:, 0] -= start
        tr, vi = model_fn(video_to_tensor(video[start:end], device), queries_to_tensor(q, device))
        tr = tr[0].detach().cpu().numpy()
        vi = vi[0].detach().cpu().numpy().astype(bool)
        for j, n in enumerate(active):
            t0 = int(q[j, 0]) + start
            tracks[t0:end, n] = tr[t0 - start:, j]
            vis[t0:end, n] = vi[t0 - start:, j]
            vis[t0, n] = True
            # Hand over at the last frame seen in the overlap, so the next window continues.
            seen = np.nonzero(vi[:, j])[0]
            handover = seen[seen >= max(t0 - start, end - start - (window - step))]
            if len(handover) and end < T:
                k = int(handover[-1])
                current[n] = (start + k, *tr[k, j])
            else:
                current[n, 0] = -1  # finished or lost for good
    return tracks, vis


class CoTracker3(Tracker):
    """CoTracker3 online model in sliding windows (the model the maintainers recommend for
    long videos). Licence: CC-BY-NC-4.0."""

    name = "cotracker3"

    def __init__(self, *, repo: str | Path | None = None, checkpoint: str | Path | None = None,
                 variant: str = "cotracker3_offline", window: int = 48, step: int = 32,
                 device: str | None = None, random_weights: bool = False):
        self.repo, self.checkpoint, self.variant = repo, checkpoint, variant
        # The real architecture without its weights (a local clone only): for measuring speed
        # and memory and testing the plumbing. Its tracks are meaningless.
        self.random_weights = random_weights
        self.window, self.step = window, step
        self.device = device
        self._model = None

    def params(self) -> dict:
        out = {"variant": self.variant, "window": self.window, "step": self.step,
               "licence": LICENCE}
        if self.random_weights:
            out["random_weights"] = True
        return out

    def _load(self):
        if self._model is not None:
            return self._model
        import torch

        device = self.device or ("cuda" if torch.cuda.is_available() else "cpu")
        try:
            if self.repo is not None:
                repo = Path(self.repo)
                if not (repo / "hubconf.py").exists():
                    raise TrackerError(f"{repo} is not a co-tracker clone (no hubconf.py). "
                                       + HOW_TO_GET)
                kwargs = {}
                if self.random_weights:
                    if self.checkpoint is not None:
                        raise TrackerError("random weights and a checkpoint exclude each other")
                    kwargs = {"pretrained": False}
                if self.checkpoint is not None:
                    if not Path(self.checkpoint).exists():
                        raise TrackerError(f"checkpoint {self.checkpoint} does not exist. "
                                           + HOW_TO_GET)
                    kwargs = {"pretrained": False}
                model = torch.hub.load(str(repo), self.variant, source="local", **kwargs)
                if self.checkpoint is not None:
                    state = torch.load(self.checkpoint, map_location="cpu")
                    model.model.load_state_dict(state.get("model", state))
            else:
                if self.random_weights:
                    raise TrackerError("random CoTracker3 weights need a local clone (repo=)")
                model = torch.hub.load(HUB_REPO, self.variant)
        except TrackerError:
            raise
        except Exception as exc:  # hub/network/checkpoint failures all mean "not available"
            raise TrackerError(f"could not load CoTracker3 ({type(exc).__name__}: {exc}). "
                               + HOW_TO_GET) from exc
        self._device = device
        self._model = model.to(device).eval()
        return self._model

    def track(self, video: np.ndarray, queries: np.ndarray, **_context):
        import torch

        check_inputs(video, queries)
        if len(video) < 4:
            raise TrackerError(f"CoTracker3 needs at least 4 frames, got {len(video)}")
        model = self._load()

        def run(video_t, queries_t):
            with torch.inference_mode():
                return model(video_t, queries=queries_t, backward_tracking=False)

        return track_in_windows(run, video, queries, window=self.window, step=self.step,
                                device=self._device)

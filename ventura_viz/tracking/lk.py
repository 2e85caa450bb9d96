"""Pyramidal Lucas-Kanade tracking (OpenCV) with a forward-backward consistency check.

Honest visibility: a point is visible in a frame only when LK converged there and tracking it
back lands on where it came from (within `fb_threshold` px). A lost point keeps moving with the
median motion of its visible neighbours (the ground flow) while invisible, and is re-detected
by matching its last good appearance near that prediction.

With odometry and intrinsics (when the recording has them) the prediction for the next frame
is the ground-plane reprojection of each point through the relative camera motion, instead of
constant velocity: LK then starts next to the answer even where the ground is strongly
foreshortened, and a lost crumb is carried along the ground until it is re-detected. The
pixels still decide: a point is only visible where LK converges and passes the
forward-backward check, so occluders and odometry errors are not papered over.
"""

from __future__ import annotations

import cv2
import numpy as np

from ventura_viz.tracking.base import Tracker, check_inputs


def ground_reprojection(points: np.ndarray, cam_a: np.ndarray, cam_b: np.ndarray,
                        K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of camera A cast onto the world ground plane (z = 0) and projected into camera B
    (world-from-camera 4x4 each). Returns (N, 2) and a validity flag (ray hits the ground ahead
    of both cameras)."""
    Kinv = np.linalg.inv(K)
    rays = np.c_[points, np.ones(len(points))] @ Kinv.T
    d = rays @ cam_a[:3, :3].T
    C = cam_a[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(d[:, 2] < -1e-6, -C[2] / d[:, 2], np.nan)
    ground = C + d * s[:, None]
    inv = np.linalg.inv(cam_b)
    p = ground @ inv[:3, :3].T + inv[:3, 3]
    ok = np.isfinite(p[:, 2]) & (p[:, 2] > 0.05) & (s < 60)
    z = np.where(ok, p[:, 2], 1.0)
    uv = (p[:, :2] / z[:, None]) @ K[:2, :2].T + K[:2, 2]
    return np.where(ok[:, None], uv, points).astype(np.float32), ok


class LKTracker(Tracker):
    name = "lk"
    needs_geometry = True  # optional: odometry improves the initial guess when present

    def __init__(self, *, win_size: int = 21, levels: int = 4, fb_threshold: float = 1.0,
                 min_eigen: float = 1e-3, redetect_ncc: float = 0.85, patch: int = 9,
                 search: int = 12, max_lost: int = 15, use_odometry: bool = True,
                 equalize: bool = True):
        self.use_odometry, self.equalize = use_odometry, equalize
        # Local contrast equalisation: grass and gravel are low-contrast after JPEG, and LK's
        # corner strength (and the FB check) improves with the texture stretched.
        self._clahe = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8))
        self.win_size, self.levels, self.fb_threshold = win_size, levels, fb_threshold
        self.min_eigen, self.redetect_ncc = min_eigen, redetect_ncc
        self.patch, self.search, self.max_lost = patch, search, max_lost
        self._criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03)

    def params(self) -> dict:
        return {"win_size": self.win_size, "levels": self.levels,
                "fb_threshold": self.fb_threshold, "min_eigen": self.min_eigen,
                "redetect_ncc": self.redetect_ncc, "max_lost": self.max_lost,
                "use_odometry": self.use_odometry, "equalize": self.equalize}

    def _lk(self, img0, img1, p0: np.ndarray, guess: np.ndarray | None = None):
        flags = cv2.OPTFLOW_LK_GET_MIN_EIGENVALS
        if guess is not None:
            flags |= cv2.OPTFLOW_USE_INITIAL_FLOW
        p1, st, _ = cv2.calcOpticalFlowPyrLK(
            img0, img1, p0.reshape(-1, 1, 2).astype(np.float32),
            None if guess is None else guess.reshape(-1, 1, 2).astype(np.float32).copy(),
            winSize=(self.win_size, self.win_size), maxLevel=self.levels,
            criteria=self._criteria, flags=flags, minEigThreshold=self.min_eigen)
        return p1.reshape(-1, 2), st.reshape(-1).astype(bool)

    def track(self, video: np.ndarray, queries: np.ndarray, *, poses: np.ndarray | None = None,
              intrinsics=None, mount=None, **_context):
        check_inputs(video, queries)
        cams = None
        if self.use_odometry and poses is not None and intrinsics is not None and \
                len(poses) == len(video):
            from ventura_viz.geometry import CameraMount

            cams = poses @ (mount or CameraMount()).robot_from_camera()
            K = intrinsics.K
        T, H, W = video.shape[:3]
        N = len(queries)
        tracks = np.zeros((T, N, 2), np.float32)
        vis = np.zeros((T, N), bool)
        if N == 0:
            return tracks, vis
        q_t = queries[:, 0].astype(int)
        pos = queries[:, 1:].astype(np.float32).copy()     # current estimate
        alive = np.zeros(N, bool)                            # started and not dropped
        visible = np.zeros(N, bool)
        lost_for = np.zeros(N, np.int32)
        templates = np.zeros((N, self.patch, self.patch), np.uint8)  # 8-bit: faster NCC
        half = self.patch // 2

        def grab(gray, xy):
            return cv2.getRectSubPix(gray, (self.patch, self.patch), (float(xy[0]), float(xy[1])))

        prev_gray = None
        velocity = np.zeros((N, 2), np.float32)             # last frame-to-frame motion
        for t in range(T):
            gray = cv2.cvtColor(video[t], cv2.COLOR_RGB2GRAY)
            if self.equalize:
                gray = self._clahe.apply(gray)
            if prev_gray is not None and alive.any():
                idx = np.nonzero(alive)[0]
                # Constant-velocity guess: ground points accelerate across the image in a
                # smooth way, and a good start keeps LK inside its convergence basin. With
                # odometry: where the ground under each point moves to.
                guess = pos[idx] + velocity[idx]
                on_ground = np.zeros(len(idx), bool)
                if cams is not None:
                    pred, on_ground = ground_reprojection(pos[idx], cams[t - 1], cams[t], K)
                    guess = np.where(on_ground[:, None], pred, guess)
                p1, ok_f = self._lk(prev_gray, gray, pos[idx], guess)
                p0b, ok_b = self._lk(gray, prev_gray, p1)
                fb = np.linalg.norm(p0b - pos[idx], axis=1)
                good = ok_f & ok_b & (fb < self.fb_threshold) & visible[idx]
                # Ground flow from the well-tracked points moves the lost ones.
                anchors = pos[idx[good]].copy()
                flow = p1[good] - anchors
                for j in np.nonzero(~good)[0]:
                    n = idx[j]
                    if on_ground[j]:
                        pos[n] = guess[j]
                    elif len(flow):
                        d = np.linalg.norm(anchors - pos[n], axis=1)
                        near = np.argsort(d)[:8]
                        pos[n] = pos[n] + np.median(flow[near], axis=0)
                    lost_for[n] += 1
                velocity[idx[good]] = p1[good] - pos[idx[good]]
                pos[idx[good]] = p1[good]
                lost_for[idx[good]] = 0
                visible[idx] = good
                # Re-detection of lost points by their last good appearance.
                for n in idx[~good]:
                    if lost_for[n] > self.max_lost:
                        alive[n] = False
                        continue
                    x, y = pos[n]
                    s = self.search
                    x0, y0 = int(round(x)) - s - half, int(round(y)) - s - half
                    if x0 < 0 or y0 < 0 or x0 + 2 * s + self.patch > W or \
                            y0 + 2 * s + self.patch > H:
                        continue
                    window = gray[y0:y0 + 2 * s + self.patch, x0:x0 + 2 * s + self.patch]
                    res = cv2.matchTemplate(window, templates[n],
                                            cv2.TM_CCOEFF_NORMED)
                    _, best, _, (bx, by) = cv2.minMaxLoc(res)
                    if best >= self.redetect_ncc:
                        pos[n] = (x0 + bx + half, y0 + by + half)
                        visible[n] = True
                        lost_for[n] = 0
            # Points leave for good when they leave the image.
            outside = (pos[:, 0] < 0) | (pos[:, 0] > W - 1) | (pos[:, 1] < 0) | (pos[:, 1] > H - 1)
            alive &= ~outside
            visible &= alive
            # Start the points whose query frame is now.
            start = np.nonzero(q_t == t)[0]
            if len(start):
                pos[start] = queries[start, 1:]
                velocity[start] = 0.0
                alive[start] = True
                visible[start] = True
                lost_for[start] = 0
            for n in np.nonzero(visible)[0]:
                templates[n] = grab(gray, pos[n])
            tracks[t] = pos
            vis[t] = visible
            prev_gray = gray
        return tracks, vis

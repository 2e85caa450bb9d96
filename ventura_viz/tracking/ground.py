"""Ground-plane tracker: crumbs carried by the ground's frame-to-frame homography.

Breadcrumbs lie on the ground, and between two frames every ground pixel moves by one
homography. Estimated from many ground features at once (RANSAC), it carries crumbs across
plain asphalt or concrete where a crumb's own patch has no texture for Lucas-Kanade to hold
on to. Where a crumb does have texture, a local LK step from the homography's prediction
corrects slow drift; it is kept only when small and forward-backward consistent.

- Odometry and the camera mount, when known, predict the homography
  (H = K (R - t n^T / d) K^-1): it seeds the feature matching, picks the inliers that belong
  to the ground rather than to a wall or a car, and stands in when the image has too few
  features. Without them the tracker runs on pixels alone.
- Visibility: inside the image, below the horizon (from the mount, or the lower part of the
  image without one), and photometrically consistent: a crumb whose patch suddenly changes
  (a person or a car in front of it) is hidden until its patch looks like the ground again.
"""

from __future__ import annotations

import cv2
import numpy as np

from ventura_viz.tracking.base import Tracker, check_inputs

MAX_WIDTH = 640


def plane_homography(cam_a: np.ndarray, cam_b: np.ndarray, K: np.ndarray) -> np.ndarray | None:
    """The ground plane's (world z = 0) homography from camera A's pixels to camera B's
    (world-from-camera 4 x 4 each), or None when camera A is not above the ground."""
    A_from_B = np.linalg.inv(cam_a) @ cam_b
    B_from_A = np.linalg.inv(A_from_B)
    R, t = B_from_A[:3, :3], B_from_A[:3, 3]
    # Ground plane in camera A: n . X = d, n the world up axis seen from A (pointing to A).
    up = cam_a[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    d = float(cam_a[2, 3])
    if d <= 1e-6:
        return None
    n = -up                       # points from A towards the ground: n . X = d on the ground
    H = K @ (R + np.outer(t, n) / d) @ np.linalg.inv(K)
    return H / H[2, 2]


def apply_h(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    p = np.c_[pts, np.ones(len(pts))] @ H.T
    z = np.where(np.abs(p[:, 2]) > 1e-9, p[:, 2], 1e-9)
    return p[:, :2] / z[:, None]


def _rot(axis: int, a: float) -> np.ndarray:
    c, s_ = np.cos(a), np.sin(a)
    i, j = [(1, 2), (0, 2), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s_, s_, c
    if axis == 1:
        R[i, j], R[j, i] = s_, -s_
    return R


class GroundMotion:
    """The ground homography of a camera on a robot driving over the ground, in few numbers:
    the robot's planar motion (dx, dy, dyaw) and a small pitch and roll of the body (bumps,
    braking). Eight free homography entries fitted to features only on the sides of a plain
    road extrapolate badly into its middle; five physical ones do not."""

    def __init__(self, mount, K: np.ndarray):
        C = mount.robot_from_camera()
        self.K, self.Kinv = K, np.linalg.inv(K)
        self.Rc, self.tc = C[:3, :3], C[:3, 3]
        # Ground plane in camera A (the robot frame of A is the world): n . X = d.
        self.n = -(self.Rc.T @ np.array([0.0, 0.0, 1.0]))
        self.d = float(self.tc[2])

    def homography(self, p: np.ndarray) -> np.ndarray:
        dx, dy, dyaw, dpitch, droll = p
        Rm = _rot(2, dyaw) @ _rot(1, dpitch) @ _rot(0, droll)
        tm = np.array([dx, dy, 0.0])
        # camera B = M C, so B_from_A = C^-1 M^-1 C.
        R = self.Rc.T @ Rm.T @ self.Rc
        t = self.Rc.T @ (Rm.T @ (self.tc - tm) - self.tc)
        H = self.K @ (R + np.outer(t, self.n) / self.d) @ self.Kinv
        return H / H[2, 2]

    def params_of(self, robot_a_from_b: np.ndarray) -> np.ndarray:
        R = robot_a_from_b[:3, :3]
        return np.array([robot_a_from_b[0, 3], robot_a_from_b[1, 3],
                         np.arctan2(R[1, 0], R[0, 0]), 0.0, 0.0])

    def fit(self, a: np.ndarray, b: np.ndarray, p0: np.ndarray, prior_w: float = 0.0,
            iterations: int = 4, scale_px: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Gauss-Newton with Cauchy weights on the flow residuals; a weak pull of the body's
        pitch and roll to zero (and to `p0`, weighted `prior_w`, when p0 is odometry)."""
        p = p0.astype(np.float64).copy()
        eps = np.array([1e-4, 1e-4, 1e-5, 1e-5, 1e-5])
        reg = np.array([prior_w, prior_w, prior_w * 10, 1e3, 1e3])
        target = np.where(np.arange(5) < 3, p0, 0.0)
        w = np.ones(len(a))
        for _ in range(iterations):
            r0 = (apply_h(self.homography(p), a) - b).ravel()
            J = np.empty((len(r0), 5))
            for k in range(5):
                q = p.copy()
                q[k] += eps[k]
                J[:, k] = ((apply_h(self.homography(q), a) - b).ravel() - r0) / eps[k]
            rr = np.linalg.norm(r0.reshape(-1, 2), axis=1)
            w = 1.0 / (1.0 + (rr / scale_px) ** 2)
            W = np.repeat(w, 2)
            A = J.T @ (J * W[:, None]) + np.diag(reg)
            g = J.T @ (W * r0) + reg * (p - target)
            try:
                step = np.linalg.solve(A, -g)
            except np.linalg.LinAlgError:
                break
            p += step
            if np.all(np.abs(step) < eps):
                break
        return p, w


class GroundHomographyTracker(Tracker):
    name = "ground"
    needs_geometry = True  # optional: odometry and the mount sharpen it when present

    def __init__(self, *, max_features: int = 150, ransac_px: float = 1.5,
                 refine: bool = True, refine_max_px: float = 2.0, occlusion_ncc: float = 0.3,
                 occlusion_mean: float = 30.0, horizon_margin_frac: float = 0.02,
                 prior_px: float = 4.0, use_odometry: bool = True):
        self.max_features, self.ransac_px = max_features, ransac_px
        self.refine, self.refine_max_px = refine, refine_max_px
        self.occlusion_ncc, self.occlusion_mean = occlusion_ncc, occlusion_mean
        self.horizon_margin_frac, self.prior_px = horizon_margin_frac, prior_px
        self.use_odometry = use_odometry
        self._lk = dict(winSize=(15, 15), maxLevel=3,
                        criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03))
        self.stats: dict = {}
        # Frame-pair homographies, kept across calls: the labeller's tracking windows overlap
        # (each frame is in about two clips), and the ground moves the same way in both.
        self._pairs: dict[tuple, tuple] = {}

    def params(self) -> dict:
        return {"max_features": self.max_features, "ransac_px": self.ransac_px,
                "refine": self.refine, "refine_max_px": self.refine_max_px,
                "occlusion_ncc": self.occlusion_ncc, "occlusion_mean": self.occlusion_mean,
                "horizon_margin_frac": self.horizon_margin_frac, "prior_px": self.prior_px,
                "use_odometry": self.use_odometry}

    # -- per frame pair ---------------------------------------------------------------------
    def _homography(self, g0, g1, ground_mask, H_prior, motion: "GroundMotion | None" = None,
                    start: np.ndarray | None = None, odometry: bool = False):
        """The ground's homography g0 -> g1, how it was found, and (with `motion`) the
        fitted ground motion parameters."""
        p0 = cv2.goodFeaturesToTrack(g0, self.max_features, 0.005, 5, mask=ground_mask,
                                     blockSize=5)
        if p0 is None or len(p0) < 8:
            return H_prior, "prior" if H_prior is not None else "none", None
        guess = None
        flags = 0
        if H_prior is not None:
            guess = apply_h(H_prior, p0.reshape(-1, 2)).astype(np.float32).reshape(-1, 1, 2)
            flags = cv2.OPTFLOW_USE_INITIAL_FLOW
        p1, st, _ = cv2.calcOpticalFlowPyrLK(g0, g1, p0, guess, flags=flags, **self._lk)
        # A forward-backward check: RANSAC alone keeps features that LK moved slightly wrong
        # (and they bias the fit on plain ground, where every feature counts).
        p0b, st2, _ = cv2.calcOpticalFlowPyrLK(g1, g0, p1, None, **self._lk)
        ok = (st.ravel() > 0) & (st2.ravel() > 0) & \
            (np.linalg.norm((p0b - p0).reshape(-1, 2), axis=1) < 0.7)
        a, b = p0.reshape(-1, 2)[ok], p1.reshape(-1, 2)[ok]
        if odometry and H_prior is not None and len(a) >= 8:
            # Only features that move roughly as the ground should: walls, cars and trees do not.
            near = np.linalg.norm(apply_h(H_prior, a) - b, axis=1) < self.prior_px
            if near.sum() >= 8:
                a, b = a[near], b[near]
        if len(a) < 8:
            return H_prior, "prior" if H_prior is not None else "none", None
        H, inl = cv2.findHomography(a, b, cv2.RANSAC, self.ransac_px, maxIters=500,
                                    confidence=0.99)
        if H is None or int(inl.sum()) < 8 or not np.all(np.isfinite(H)):
            return H_prior, "prior" if H_prior is not None else "none", None
        if motion is not None:
            keep = inl.ravel() > 0
            p, _ = motion.fit(a[keep].astype(np.float64), b[keep].astype(np.float64),
                              start if start is not None else np.zeros(5),
                              prior_w=1.0 if odometry else 0.0)
            if np.all(np.isfinite(p)):
                return motion.homography(p), "ground motion", p
        return H / H[2, 2], "features", None

    def track(self, video: np.ndarray, queries: np.ndarray, *, poses: np.ndarray | None = None,
              intrinsics=None, mount=None, frame_ids=None, **_context):
        """As `Tracker.track`; `frame_ids` (the recording's frame index of each video frame)
        lets homographies computed for one clip be reused by an overlapping one."""
        check_inputs(video, queries)
        T, H, W = video.shape[:3]
        N = len(queries)
        tracks = np.zeros((T, N, 2), np.float32)
        vis = np.zeros((T, N), bool)
        carried = np.zeros((T, N), bool)
        self.carried = carried
        # The ground's motion from the clip's first frame to each frame (image to image,
        # full resolution): what carries a mask drawn on the ground.
        chain = np.tile(np.eye(3), (T, 1, 1))
        chain_s = np.eye(3)
        self.ground_chain = chain
        if N == 0:
            return tracks, vis
        s = min(1.0, MAX_WIDTH / W)
        w, h = int(round(W * s)), int(round(H * s))
        horizon = None
        cams = K = None
        if mount is not None and intrinsics is not None:
            horizon = mount.horizon_v(intrinsics) * s
            if self.use_odometry and poses is not None and len(poses) == T:
                cams = poses @ mount.robot_from_camera()
                K = intrinsics.K.copy()
                K[:2] *= s
        # The five-number ground motion needs the true intrinsics: with a guessed focal length
        # the ground's flow does not fit any motion of the family, and the fit slides sideways.
        # Without intrinsics the free homography is used.
        motion = None
        if mount is not None and intrinsics is not None:
            Km = intrinsics.K.copy()
            Km[:2] *= s
            motion = GroundMotion(mount, Km)
        robots = poses
        last_p = np.zeros(5)
        margin = self.horizon_margin_frac * h
        top = int(np.clip((horizon + margin) if horizon is not None else 0.5 * h, 0, h - 8))
        ground_mask = np.zeros((h, w), np.uint8)
        ground_mask[top:h - 2, 2:w - 2] = 255
        half = 4

        q_t = queries[:, 0].astype(int)
        pos = queries[:, 1:].astype(np.float64) * s
        alive = np.zeros(N, bool)
        visible = np.zeros(N, bool)
        templates = np.zeros((N, (2 * half + 1) ** 2), np.float32)
        how_counts: dict[str, int] = {}
        prev = None
        for t in range(T):
            g = cv2.cvtColor(video[t], cv2.COLOR_RGB2GRAY)
            if s != 1.0:
                g = cv2.resize(g, (w, h), interpolation=cv2.INTER_AREA)
            if prev is not None and alive.any():
                H_prior = None
                p0 = last_p
                if cams is not None:
                    H_prior = plane_homography(cams[t - 1], cams[t], K)
                    p0 = motion.params_of(np.linalg.inv(robots[t - 1]) @ robots[t])
                elif motion is not None:
                    H_prior = motion.homography(last_p)   # constant velocity
                key = None if frame_ids is None else (int(frame_ids[t - 1]), int(frame_ids[t]),
                                                      w, h, id(mount))
                if key is not None and key in self._pairs:
                    Hg, how, p_fit = self._pairs[key]
                    how = "reused"
                else:
                    Hg, how, p_fit = self._homography(prev, g, ground_mask, H_prior, motion, p0,
                                                      odometry=cams is not None)
                    if key is not None:
                        self._pairs[key] = (Hg, how, p_fit)
                        while len(self._pairs) > 4096:
                            self._pairs.pop(next(iter(self._pairs)))
                if p_fit is not None:
                    last_p = p_fit
                how_counts[how] = how_counts.get(how, 0) + 1
                idx = np.nonzero(alive)[0]
                if Hg is not None:
                    pos[idx] = apply_h(Hg, pos[idx])
                    chain_s = Hg @ chain_s
                if self.refine and len(idx):
                    pos[idx] = self._refine(prev, g, pos_prev[idx], pos[idx])
            outside = (pos[:, 0] < 1) | (pos[:, 0] > w - 2) | (pos[:, 1] < 1) | (pos[:, 1] > h - 2)
            alive &= ~outside
            start = np.nonzero(q_t == t)[0]
            if len(start):
                pos[start] = queries[start, 1:] * s
                alive[start] = True
            # Visibility: below the horizon, and looking like the crumb did when last seen.
            visible = alive.copy()
            if horizon is not None:
                visible &= pos[:, 1] > horizon + margin
            idx = np.nonzero(alive)[0]
            if len(idx):
                patches = _patches(g, pos[idx], half)
                fresh = np.isin(idx, start)
                ok = self._consistent(templates[idx], patches) | fresh
                visible[idx[~ok]] = False
                follow = ok & visible[idx] & ~fresh
                templates[idx[fresh]] = patches[fresh]
                # follow slow changes of light and scale while the crumb is seen
                templates[idx[follow]] = 0.5 * templates[idx[follow]] + 0.5 * patches[follow]
            tracks[t] = pos / s
            vis[t] = visible & alive
            carried[t] = alive
            S = np.diag([s, s, 1.0])
            chain[t] = np.linalg.inv(S) @ chain_s @ S
            pos_prev = pos.copy()
            prev = g
        self.stats = {"homography": how_counts}
        # Where each point was carried while it stayed in the image, seen or not: the ground's
        # motion is known under a walker or on plain asphalt too (mask propagation uses it).
        self.carried = carried
        return tracks, vis

    def _refine(self, g0, g1, p0: np.ndarray, guess: np.ndarray) -> np.ndarray:
        """Local LK from the homography's guess; kept where small and consistent."""
        a = p0.astype(np.float32).reshape(-1, 1, 2)
        b0 = guess.astype(np.float32).reshape(-1, 1, 2)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(
            g0, g1, a, b0.copy(), winSize=(11, 11), maxLevel=1,
            criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 10, 0.03),
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW | cv2.OPTFLOW_LK_GET_MIN_EIGENVALS,
            minEigThreshold=5e-3)
        p1 = p1.reshape(-1, 2)
        # No backward pass: a refinement is kept only where LK found texture (the minimum
        # eigenvalue test) and it stays within `refine_max_px` of the ground's prediction.
        ok = (st.ravel() > 0) & (np.linalg.norm(p1 - guess, axis=1) < self.refine_max_px)
        out = guess.copy()
        out[ok] = p1[ok]
        return out

    def _consistent(self, ref: np.ndarray, patch: np.ndarray) -> np.ndarray:
        """Per crumb (rows of flattened patches): does it still look like its template?"""
        mr, mp = ref.mean(axis=1), patch.mean(axis=1)
        sr, sp = ref.std(axis=1), patch.std(axis=1)
        same_light = np.abs(mr - mp) <= self.occlusion_mean
        plain = (sr < 6) | (sp < 6)    # plain ground: only brightness and contrast can tell
        ncc = ((ref - mr[:, None]) * (patch - mp[:, None])).mean(axis=1) / \
            np.maximum(sr * sp, 1e-6)
        return same_light & np.where(plain, np.abs(sr - sp) < 12, ncc > self.occlusion_ncc)


def _patches(gray: np.ndarray, xy: np.ndarray, half: int) -> np.ndarray:
    """(N, (2 half + 1)^2) float32 patches of `gray` centred on `xy`, bilinear, in one call."""
    k = np.arange(-half, half + 1, dtype=np.float32)
    gx, gy = np.meshgrid(k, k)
    mx = (xy[:, 0:1].astype(np.float32) + gx.ravel()[None, :])
    my = (xy[:, 1:2].astype(np.float32) + gy.ravel()[None, :])
    return cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
                     ).astype(np.float32)

"""Self-calibration: the camera's height, pitch and roll from the ground's image motion.

Ground pixels move between two frames by the plane-induced homography
H = K (R - t n^T / d) K^-1: with odometry (R, t of the robot, in metres) the motion of the
ground pins down the camera's height d and the plane normal n (pitch and roll). Without
odometry the homography still gives n (so pitch and roll, and the horizon) but not the scale,
so the height stays whatever the caller assumed.

Features come from the lower part of the image, tracked by pyramidal LK with a
forward-backward check; non-ground features (cars, walls, people) are outliers, handled by a
robust loss and a refit without the worst residuals. The spread of refits over resampled
frame pairs gives the uncertainty.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ventura_viz.geometry import CameraMount, assumed_intrinsics
from ventura_viz.io.recording import CameraIntrinsics, Recording

MAX_WIDTH = 640          # processing width: features and LK at this scale
GROUND_ROWS = 0.6        # features from rows below this fraction of the image height
MIN_MOVE_M = 0.03        # frame pairs span at least this much travel (with odometry): more
                         # and the ground near a low camera moves too far for LK
MAX_GAP = 6              # ... and at most this many frames
MIN_DRIVEN_M = 1.0       # less odometry travel in the whole recording and the fit is not to
                         # be trusted, whatever its bootstrap spread says: the pairs then
                         # share one tiny baseline, so they agree with each other, not with
                         # the mount (0.09 m driven: height 0.53 +- 0.02 m, true 0.44 m)


@dataclass
class Calibration:
    values: dict[str, float]
    std: dict[str, float]
    source: str
    notes: list[str] = field(default_factory=list)
    pairs: int = 0
    inliers: int = 0
    rms_px: float = float("nan")


def _gray(rec: Recording, i: int, scale: float) -> np.ndarray:
    img = cv2.cvtColor(rec.frame(i), cv2.COLOR_RGB2GRAY)
    if scale != 1.0:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return img


def ground_correspondences(a: np.ndarray, b: np.ndarray, *, top_frac: float = GROUND_ROWS,
                           max_corners: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """Features of the lower image in `a` and where LK finds them in `b` (both (M, 2)),
    forward-backward checked."""
    h, w = a.shape
    mask = np.zeros_like(a)
    mask[int(top_frac * h):h - 2, 2:w - 2] = 255
    small = w < 400   # small or blurry images: closer and weaker corners still track well
    p0 = cv2.goodFeaturesToTrack(a, max_corners, 0.002 if small else 0.005, 3 if small else 6,
                                 mask=mask, blockSize=3 if small else 5)
    if p0 is None or len(p0) < 8:
        return np.zeros((0, 2), np.float32), np.zeros((0, 2), np.float32)
    lk = dict(winSize=(15, 15) if small else (21, 21), maxLevel=3 if small else 4,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    p1, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, **lk)
    p0b, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, None, **lk)
    ok = (st.ravel() > 0) & (st2.ravel() > 0) & (np.linalg.norm((p0b - p0).reshape(-1, 2),
                                                                axis=1) < (0.7 if small else 0.5))
    return p0.reshape(-1, 2)[ok], p1.reshape(-1, 2)[ok]


def _frame_pairs(rec: Recording, max_pairs: int) -> list[tuple[int, int]]:
    n = len(rec)
    poses = rec.poses
    starts = np.unique(np.linspace(0, max(n - 2, 0), min(max_pairs, max(n - 1, 1))).astype(int))
    pairs = []
    for i in starts:
        if poses is None:
            j = min(i + 2, n - 1)
        else:
            j = i + 1
            while j < n - 1 and j - i < MAX_GAP and \
                    np.linalg.norm(poses[j, :3, 3] - poses[i, :3, 3]) < MIN_MOVE_M:
                j += 1
            if np.linalg.norm(poses[j, :3, 3] - poses[i, :3, 3]) < 0.02:
                continue  # standing still: the ground does not move
        if j > i:
            pairs.append((int(i), int(j)))
    return pairs


def _mount(theta: np.ndarray, base: CameraMount) -> CameraMount:
    return CameraMount(height_m=float(theta[0]), pitch_deg=float(theta[1]),
                       roll_deg=float(theta[2]), forward_m=base.forward_m,
                       lateral_m=base.lateral_m, yaw_deg=base.yaw_deg)


def _predict(theta, base: CameraMount, K, Kinv, x0, motions, pair_of) -> np.ndarray:
    """Where ground pixels x0 (M, 2) of frame i land in frame j under mount `theta`."""
    C = _mount(theta, base).robot_from_camera()
    Cinv = np.linalg.inv(C)
    rays = np.c_[x0, np.ones(len(x0))] @ Kinv.T @ C[:3, :3].T      # robot-frame directions
    dz = rays[:, 2]
    s = np.where(dz < -1e-6, -C[2, 3] / np.where(dz < -1e-6, dz, -1.0), np.nan)
    X = C[:3, 3] + rays * s[:, None]                                 # ground, robot frame i
    out = np.full_like(x0, np.nan, dtype=np.float64)
    for p, M in enumerate(motions):                                  # M: robot_i_from_robot_j
        sel = pair_of == p
        A = Cinv @ np.linalg.inv(M)
        q = X[sel] @ A[:3, :3].T + A[:3, 3]
        z = np.where(q[:, 2] > 1e-3, q[:, 2], np.nan)
        out[sel] = (q[:, :2] / z[:, None]) @ K[:2, :2].T + K[:2, 2]
    return out


def _residuals(theta, base, K, Kinv, x0, x1, motions, pair_of, penalty=50.0):
    pred = _predict(theta, base, K, Kinv, x0, motions, pair_of)
    r = (pred - x1).ravel()
    return np.where(np.isfinite(r), np.clip(r, -penalty, penalty), penalty)


def _fit(theta0, args, f_scale):
    from scipy.optimize import least_squares

    return least_squares(_residuals, theta0, args=args, loss="soft_l1", f_scale=f_scale,
                         bounds=([0.03, -45.0, -30.0], [20.0, 80.0, 30.0]), x_scale=[0.3, 2, 2],
                         max_nfev=200)


def self_calibrate(rec: Recording, *, prior: CameraMount | None = None, max_pairs: int = 20,
                   bootstrap: int = 8, seed: int = 0, progress=None) -> Calibration:
    """Estimate the camera's height, pitch and roll from `rec` (height only with odometry)."""
    prior = prior or CameraMount(height_m=1.0, pitch_deg=0.0)
    w, h = rec.image_size
    intr = rec.intrinsics
    notes = []
    if intr is None:
        intr = assumed_intrinsics(w, h)
        notes.append("no camera intrinsics: assumed a 65 degree horizontal field of view")
    scale = min(1.0, MAX_WIDTH / w)
    K = intr.K.copy()
    K[:2] *= scale
    Kinv = np.linalg.inv(K)
    pairs = _frame_pairs(rec, max_pairs)
    poses = rec.poses
    x0s, x1s, owners, motions = [], [], [], []
    foe_rows: list[float] = []
    cache: dict[int, np.ndarray] = {}
    from ventura_viz.errors import FrameDecodeError

    for p, (i, j) in enumerate(pairs):
        try:
            a = cache.pop(i, None)
            a = _gray(rec, i, scale) if a is None else a
            b = _gray(rec, j, scale)
        except FrameDecodeError:
            continue   # a frame that does not decode: use the other pairs
        cache[j] = b
        x0, x1 = ground_correspondences(a, b)
        if poses is None:
            f0, f1 = ground_correspondences(a, b, top_frac=0.0)
            foe = focus_of_expansion(f0.astype(np.float64), f1.astype(np.float64))
            if foe is not None and 0 <= foe[1] < a.shape[0] and -a.shape[1] < foe[0] < 2 * a.shape[1]:
                foe_rows.append((float(foe[0]), float(foe[1])))
        if progress is not None:
            progress(p + 1, len(pairs))
        if len(x0) < 8:
            continue
        x0s.append(x0)
        x1s.append(x1)
        owners.append(np.full(len(x0), len(motions)))
        motions.append(np.linalg.inv(poses[i]) @ poses[j] if poses is not None else (i, j))
    if not motions:
        return Calibration({}, {}, "self-calibration failed", notes + [
            "self-calibration found no trackable ground features; the mount stays assumed"])
    x0 = np.concatenate(x0s).astype(np.float64)
    x1 = np.concatenate(x1s).astype(np.float64)
    pair_of = np.concatenate(owners)
    if poses is None:
        return _calibrate_without_odometry(x0, x1, pair_of, K, prior, notes, foe_rows)
    f_scale = 1.0
    base = prior
    args = (base, K, Kinv, x0, x1, motions, pair_of)
    # A coarse grid first: the soft-L1 cost has local minima (the ground's flow can also be
    # explained by a higher camera pitched further down).
    best = None
    for hh in (0.25, 0.6, 1.5, 4.0):
        for pp in (-5.0, 5.0, 15.0, 30.0):
            r = _residuals(np.array([hh, pp, 0.0]), *args)
            cost = np.sum(np.sqrt(1 + (r / f_scale) ** 2) - 1)
            if best is None or cost < best[0]:
                best = (cost, np.array([hh, pp, 0.0]))
    fit = _fit(best[1], args, f_scale)
    # Drop what the fitted ground does not explain (not ground, or badly tracked), then refit.
    r = np.linalg.norm(_residuals(fit.x, *args).reshape(-1, 2), axis=1)
    keep = r < max(2.0, 3 * np.median(r))
    if keep.sum() >= 20:
        x0, x1, pair_of = x0[keep], x1[keep], pair_of[keep]
        args = (base, K, Kinv, x0, x1, motions, pair_of)
        fit = _fit(fit.x, args, f_scale)
    theta = fit.x
    rms = float(np.sqrt(np.mean(_residuals(theta, *args) ** 2)))
    # Uncertainty: refits on frame pairs drawn with replacement.
    rng = np.random.default_rng(seed)
    draws = []
    n_pairs = len(motions)
    for _ in range(bootstrap if n_pairs >= 3 else 0):
        pick = rng.integers(0, n_pairs, n_pairs)
        sel = np.concatenate([np.nonzero(pair_of == k)[0] for k in pick])
        remap = np.concatenate([np.full((pair_of == k).sum(), m) for m, k in enumerate(pick)])
        sub = (base, K, Kinv, x0[sel], x1[sel], [motions[k] for k in pick], remap)
        draws.append(_fit(theta, sub, f_scale).x)
    std = np.std(draws, axis=0) if draws else np.full(3, np.nan)
    values = {"height_m": float(theta[0]), "pitch_deg": float(theta[1]),
              "roll_deg": float(theta[2])}
    std_d = {k: float(s) for k, s in zip(values, std) if np.isfinite(s)}
    src = f"self-calibration ({n_pairs} frame pairs, {len(x0)} ground features, " \
          f"rms {rms / scale:.1f} px)"
    driven = float(np.sum(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)))
    if driven < MIN_DRIVEN_M:
        notes.append(f"the robot drove only {driven:.2f} m in this recording: too little to "
                     "measure the mount from, whatever the +- says; give the mount, or "
                     "calibrate on a longer drive of the same robot")
    elif std_d.get("height_m", 0) > 0.2 * values["height_m"] or \
            std_d.get("pitch_deg", 0) > 3 or rms / scale > 4.0:
        notes.append("self-calibration is poorly constrained here (little motion or little "
                     "ground texture): check it in the app or give the mount")
    return Calibration(values, std_d, src, notes, n_pairs, int(len(x0)), rms / scale)


def _normal_to_pitch_roll(n: np.ndarray) -> tuple[float, float]:
    """Pitch and roll (degrees) of a camera whose ground normal (pointing up, camera axes) is
    n. For roll 0: n = (0, -cos p, -sin p)."""
    n = n / np.linalg.norm(n)
    # Undo roll first: the roll turns n within the optical x-y plane.
    roll = np.degrees(np.arctan2(-n[0], -n[1]))
    c = np.hypot(n[0], n[1])
    pitch = np.degrees(np.arctan2(-n[2], c))
    return float(pitch), float(roll)


def focus_of_expansion(x0: np.ndarray, x1: np.ndarray, iterations: int = 5) -> np.ndarray | None:
    """The point all flow vectors x0 -> x1 point away from (a camera moving forward), by
    iteratively reweighted least squares on the flow lines; None when the flow is too small."""
    d = x1 - x0
    mag = np.linalg.norm(d, axis=1)
    ok = mag > 1.0
    if ok.sum() < 12:
        return None
    x0, d, mag = x0[ok], d[ok], mag[ok]
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1) / mag[:, None]   # normal of each flow line
    c = np.sum(nrm * x0, axis=1)
    w = np.ones(len(c))
    p = None
    for _ in range(iterations):
        A = nrm * w[:, None]
        try:
            p = np.linalg.solve(A.T @ nrm + 1e-9 * np.eye(2), A.T @ c)
        except np.linalg.LinAlgError:
            return None
        r = np.abs(nrm @ p - c)
        w = 1.0 / np.maximum(r, 2.0)                                   # Cauchy-like
    return p


def _calibrate_without_odometry(x0, x1, pair_of, K, prior: CameraMount, notes,
                                foe_rows=None) -> Calibration:
    """Pitch from the focus of expansion of the whole image's flow (a robot driving on the
    ground heads at the horizon, so the FOE's row is the horizon's row); roll from the ground
    homography's normal, kept only when the frame pairs agree on it."""
    pitches, rolls = [], []
    for p in np.unique(pair_of):
        a, b = x0[pair_of == p], x1[pair_of == p]
        if len(a) < 12 or np.median(np.linalg.norm(b - a, axis=1)) < 0.5:
            continue
        H, inl = cv2.findHomography(a, b, cv2.RANSAC, 1.5)
        if H is None or inl.sum() < 10:
            continue
        n_sol, Rs, ts, ns = cv2.decomposeHomographyMat(H, K)
        idx = list(range(n_sol))
        try:
            good = cv2.filterHomographyDecompByVisibleRefpoints(
                Rs, ns, a.reshape(-1, 1, 2).astype(np.float32),
                b.reshape(-1, 1, 2).astype(np.float32))
            if good is not None and len(good):
                idx = [int(k) for k in np.ravel(good)]
        except cv2.error:
            pass
        # The ground's normal is mostly along the camera's y axis (up is -y).
        cands = [ns[k].ravel() for k in idx if abs(ns[k].ravel()[1]) > 0.5]
        if not cands:
            continue
        n = max(cands, key=lambda v: abs(v[1]))
        pitch, roll = _normal_to_pitch_roll(-n if n[1] > 0 else n)
        pitches.append(pitch)
        rolls.append(roll)
    def mad(v) -> float:
        return float(1.4826 * np.median(np.abs(np.asarray(v) - np.median(v))))

    foe_pitch = [float(np.degrees(np.arctan2(K[1, 2] - v, K[1, 1]))) for _, v in (foe_rows or [])]
    # The heading's column: a camera turned left of the direction of travel sees it right of
    # centre (a dashcam is rarely mounted straight).
    foe_yaw = [float(np.degrees(np.arctan2(u - K[0, 2], K[0, 0]))) for u, _ in (foe_rows or [])]
    values, std = {}, {}
    if len(foe_pitch) >= 3:
        values["pitch_deg"] = float(np.median(foe_pitch))
        std["pitch_deg"] = mad(foe_pitch) / np.sqrt(len(foe_pitch))
        how = f"{len(foe_pitch)} focus-of-expansion estimates"
    elif len(pitches) >= 2:
        values["pitch_deg"] = float(np.median(pitches))
        std["pitch_deg"] = mad(pitches) / np.sqrt(len(pitches))
        how = f"{len(pitches)} ground homographies"
    else:
        return Calibration({}, {}, "self-calibration failed", notes + [
            "no odometry and too little image motion to estimate the camera's pitch"])
    if len(foe_yaw) >= 3:
        values["yaw_deg"] = float(np.median(foe_yaw))
        std["yaw_deg"] = mad(foe_yaw) / np.sqrt(len(foe_yaw))
    if len(rolls) >= 3 and mad(rolls) < 3.0:
        values["roll_deg"] = float(np.median(rolls))
        std["roll_deg"] = mad(rolls) / np.sqrt(len(rolls))
    notes.append("no odometry: pitch from the image motion; the camera height (so the metric "
                 "scale) cannot be measured and stays assumed")
    return Calibration(values, std, f"self-calibration without odometry ({how})", notes,
                       len(foe_pitch) or len(pitches), int(len(x0)))

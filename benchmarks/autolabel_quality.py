"""Auto-label quality against the sample world's exact ground truth.

Generates fresh sample-world episodes in the run (not only the committed ones), labels each with
every tracker available offline (lk, geometric baseline), and scores fitted masks by IoU against
/ground_truth/path_mask on frames whose true path covers >= 1% of the image.
Keys: median_iou (the default tracker, target >= 0.8 and >= 0.05 above the geometric
baseline), median_iou_<tracker> for each tracker, failed_fraction, frames_scored, and per task
type; mount_height_error_frac / mount_pitch_error_deg: self-calibration against the true mount.
`lk` uses the recording's odometry for its initial guesses; `lk_pixels` is the same tracker
from pixels alone (what a recording without odometry gets).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import emit  # noqa: E402

from ventura_viz.jobs.autolabel import AutolabelConfig, autolabel_recording  # noqa: E402
from ventura_viz.metrics import mask_iou  # noqa
from ventura_viz.sim.episode import EpisodeConfig, generate_episode  # noqa: E402
from ventura_viz.vocab import TASK_TYPES  # noqa: E402
from ventura_viz.store import Workspace  # noqa: E402


def score(ws: Workspace) -> tuple[list[float], dict[str, list[float]], int, int]:
    ious, per_task, failed, total = [], {}, 0, 0
    for row in ws.store.recordings():
        task = row.info.get("task", {}).get("task_type", "unknown")
        table = ws.store.mask_table(row.id)
        for f, meta in table["auto"].items():
            gt = ws.store.get_mask(row.id, f, "ground_truth")[0]
            if gt.mean() < 0.01:
                continue
            total += 1
            if not meta["success"]:
                failed += 1
                continue
            iou = mask_iou(ws.store.get_mask(row.id, f, "auto")[0], gt)
            ious.append(iou)
            per_task.setdefault(task, []).append(iou)
    return ious, per_task, failed, total


def mount_errors(ws: Workspace, result: dict) -> None:
    """Self-calibrated mount against the sample world's truth (episodes made with realism
    carry it in their `scene.truth` metadata and nothing in `scene.robot`)."""
    import json

    h_err, p_err = [], []
    for row in ws.store.recordings():
        rec = ws.open_recording(row.id)
        truth = rec.metadata.get("mcap_metadata", {}).get("scene", {}).get("truth")
        geo = ws.store.geometry(row.id)
        if not truth or not geo or not geo["source"].get("height_m", "").startswith("self"):
            continue
        t = json.loads(truth)
        h_err.append(abs(geo["height_m"] - t["camera_height_m"]) / t["camera_height_m"])
        p_err.append(abs(geo["pitch_deg"] - t["camera_pitch_deg"]))
    if h_err:
        result["mount_height_error_frac_median"] = round(float(np.median(h_err)), 4)
        result["mount_height_error_frac_max"] = round(float(np.max(h_err)), 4)
        result["mount_pitch_error_deg_median"] = round(float(np.median(p_err)), 3)
        result["mount_pitch_error_deg_max"] = round(float(np.max(p_err)), 3)
        result["mount_within_targets"] = int(sum(h < 0.1 and p < 2.0
                                                 for h, p in zip(h_err, p_err)))
        result["mount_estimates"] = len(h_err)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--trackers", nargs="+", default=["ground", "lk", "geometric"],
                    choices=["ground", "lk", "lk_pixels", "geometric"])
    args = ap.parse_args()
    result: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        eps = []
        for i in range(args.episodes):
            p = Path(tmp) / f"ep{i}.mcap"
            generate_episode(EpisodeConfig(seed=args.seed * 100 + i,
                                           task_type=TASK_TYPES[i % len(TASK_TYPES)]), p)
            eps.append(p)
        for tracker in args.trackers:
            ws = Workspace(Path(tmp) / f"ws_{tracker}")
            cfg = (AutolabelConfig(tracker="lk", tracker_options={"use_odometry": False})
                   if tracker == "lk_pixels" else AutolabelConfig(tracker=tracker))
            for p in eps:
                autolabel_recording(ws, p, cfg)
            ious, per_task, failed, total = score(ws)
            if tracker == AutolabelConfig().tracker:
                mount_errors(ws, result)
            result[f"median_iou_{tracker}"] = round(float(np.median(ious)), 4) if ious else 0.0
            result[f"failed_fraction_{tracker}"] = round(failed / max(total, 1), 4)
            for task, v in sorted(per_task.items()):
                result[f"median_iou_{tracker}_{task}"] = round(float(np.median(v)), 4)
            if tracker == AutolabelConfig().tracker:
                result["frames_scored"] = total
                result["median_iou"] = result[f"median_iou_{tracker}"]
                result["failed_fraction"] = result[f"failed_fraction_{tracker}"]
    result["target_median_iou"] = 0.8
    if "median_iou_geometric" in result and "median_iou" in result:
        result["margin_over_geometric"] = round(result["median_iou"]
                                                - result["median_iou_geometric"], 4)
    from dataclasses import asdict

    emit(result, args, autolabel_defaults=asdict(AutolabelConfig()))


if __name__ == "__main__":
    main()

"""Auto-label quality on real logs that carry a ground-truth path mask.

For every recording in --data (default ../shared/data/real when present) that has a
/ground_truth/path_mask channel, auto-labels it with default settings (no geometry flags: the
robot's geometry comes from the log or self-calibration, exactly as a new user gets it) with
each tracker, and scores every frame whose ground truth covers >= 1% of the image:

- median_iou_all: median IoU over those frames, frames the labeller flags failed counted as 0;
- median_iou_labelled: median over the frames it did label;
- failed_fraction: share of those frames flagged failed;
- fps: frames auto-labelled per second (tracking + fitting + store writes).

Top-level keys are for the default tracker, overall (the median over every scored frame of
every recording); `recordings` lists each recording per tracker. Nothing here knows anything
about particular files: it labels whatever DIR holds.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import emit, peak_rss_mb  # noqa: E402

from ventura_viz.io import expand_paths, open_recording  # noqa: E402
from ventura_viz.jobs.autolabel import AutolabelConfig, autolabel_recording  # noqa: E402
from ventura_viz.metrics import mask_iou  # noqa: E402
from ventura_viz.store import Workspace  # noqa: E402
from ventura_viz.vocab import GROUND_TRUTH_MASK_TOPIC, TRACKERS  # noqa: E402

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"


def with_ground_truth(data: Path) -> list[Path]:
    from ventura_viz.errors import VenturaError

    found = []
    try:
        candidates = expand_paths([data])
    except VenturaError:   # a folder without recordings
        return []
    for p in candidates:
        try:
            rec = open_recording(p)
        except Exception:  # not a recording this tool reads: not part of the benchmark
            continue
        if GROUND_TRUTH_MASK_TOPIC in rec.channels:
            found.append(p)
    return found


def score(ws: Workspace, rec_id: int) -> tuple[list[float], int, int]:
    """IoUs of labelled frames, failed count, scored count."""
    table = ws.store.mask_table(rec_id)
    ious, failed, total = [], 0, 0
    for f in sorted(table["ground_truth"]):
        gt = ws.store.get_mask(rec_id, f, "ground_truth")[0]
        if gt.mean() < 0.01:
            continue
        total += 1
        meta = table["auto"].get(f)
        if meta is None or not meta["success"]:
            failed += 1
            continue
        ious.append(mask_iou(ws.store.get_mask(rec_id, f, "auto")[0], gt))
    return ious, failed, total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA,
                    help="folder of recordings (default: ../shared/data/real)")
    ap.add_argument("--trackers", nargs="+", default=None, choices=TRACKERS,
                    help=f"trackers to compare (default: the default one, then the others "
                         f"that run offline; from {', '.join(TRACKERS)})")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    default = AutolabelConfig().tracker
    trackers = args.trackers or [default] + [t for t in TRACKERS
                                             if t not in (default, "cotracker3")]
    if not args.data.exists():
        emit({"skipped": f"{args.data} does not exist", "recordings": []}, args)
        return
    paths = with_ground_truth(args.data)
    if not paths:
        emit({"skipped": f"no recording with a {GROUND_TRUTH_MASK_TOPIC} channel in {args.data}",
              "recordings": [], "median_iou_all": None, "failed_fraction": None}, args,
             trackers=trackers)
        return
    result: dict = {"recordings": [], "default_tracker": default}
    per_tracker: dict[str, dict] = {t: {"all": [], "labelled": [], "failed": 0, "total": 0,
                                        "frames": 0, "seconds": 0.0} for t in trackers}
    with tempfile.TemporaryDirectory() as tmp:
        for p in paths:
            entry: dict = {"recording": p.name}
            for tracker in trackers:
                ws = Workspace(Path(tmp) / f"ws_{tracker}_{p.stem}")
                t0 = time.perf_counter()
                res = autolabel_recording(ws, p, AutolabelConfig(tracker=tracker))
                dt = time.perf_counter() - t0
                row = ws.store.find_recording(p.name)
                ious, failed, total = score(ws, row.id)
                all_ = ious + [0.0] * failed
                acc = per_tracker[tracker]
                acc["all"] += all_
                acc["labelled"] += ious
                acc["failed"] += failed
                acc["total"] += total
                acc["frames"] += res.frames
                acc["seconds"] += dt
                geo = ws.store.geometry(row.id)
                entry[tracker] = {
                    "median_iou_all": round(float(np.median(all_)), 4) if all_ else 0.0,
                    "median_iou_labelled": round(float(np.median(ious)), 4) if ious else 0.0,
                    "failed_fraction": round(failed / max(total, 1), 4),
                    "frames_scored": total, "fps": round(res.frames / dt, 2),
                    "geometry": {k: round(v, 3) for k, v in geo.items()
                                 if isinstance(v, float)},
                    "geometry_source": {k: geo["source"].get(k) for k in ("height_m",
                                                                          "pitch_deg",
                                                                          "width_m")},
                }
                ws.store.close()
            result["recordings"].append(entry)
    for tracker, acc in per_tracker.items():
        suffix = "" if tracker == default else f"_{tracker}"
        result[f"median_iou_all{suffix}"] = round(float(np.median(acc["all"])), 4) \
            if acc["all"] else 0.0
        result[f"median_iou_labelled{suffix}"] = round(float(np.median(acc["labelled"])), 4) \
            if acc["labelled"] else 0.0
        result[f"failed_fraction{suffix}"] = round(acc["failed"] / max(acc["total"], 1), 4)
        result[f"fps{suffix}"] = round(acc["frames"] / max(acc["seconds"], 1e-9), 2)
    result["frames_scored"] = per_tracker[default]["total"]
    result["targets"] = {"median_iou_all_each": 0.7, "failed_fraction_max": 0.2}
    result["peak_rss_mb"] = round(peak_rss_mb(), 1)
    emit(result, args, trackers=trackers, data=str(args.data),
         recordings_found=[p.name for p in paths], autolabel="AutolabelConfig() defaults")


if __name__ == "__main__":
    main()

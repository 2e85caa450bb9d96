"""Picture of auto-labels on real logs: auto-labels the recordings given (default settings, no
geometry flags) and draws, for a few frames each, the auto mask, the ground truth's outline
(when the log has one) and the crumbs, with the resolved geometry in the caption.

    python apps/real_masks.py ../shared/data/real/kitti06_straight.mcap \
        ../shared/data/real/kitti01_curve.mcap --out docs/images/real_masks.png
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import cv2
import numpy as np

from ventura_viz.jobs.autolabel import AutolabelConfig, autolabel_recording
from ventura_viz.store import Workspace
from ventura_viz.vocab import MASK_CLASSES

AUTO = MASK_CLASSES["auto"].colour
TRUTH = MASK_CLASSES["ground_truth"].colour


def panel(ws: Workspace, row, rec, frame: int, width: int) -> np.ndarray:
    img = rec.frame(frame).astype(np.float32)
    mask = ws.store.get_mask(row.id, frame, "auto")[0]
    table = ws.store.mask_table(row.id)
    ok = table["auto"].get(frame, {}).get("success", False)
    if ok:
        img[mask] = 0.55 * img[mask] + 0.45 * np.array(AUTO, np.float32)
    out = img.astype(np.uint8)
    if frame in table["ground_truth"]:
        gt = ws.store.get_mask(row.id, frame, "ground_truth")[0].astype(np.uint8)
        contours, _ = cv2.findContours(gt, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, TRUTH, 2)
    ts = ws.store.latest_track_set(row.id)
    if ts is not None:
        idx, pos = ts.crumbs.at_frame(frame)
        for (x, y), side in zip(pos, ts.crumbs.side[idx]):
            cv2.circle(out, (int(x), int(y)), 3, (60, 255, 60) if side == 0 else (255, 255, 60),
                       -1)
    scale = width / out.shape[1]
    out = cv2.resize(out, (width, int(round(out.shape[0] * scale))), interpolation=cv2.INTER_AREA)
    label = f"{row.name} frame {frame}" + ("" if ok else " (flagged failed)")
    cv2.putText(out, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 2)
    cv2.putText(out, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("paths", nargs="+", type=Path)
    ap.add_argument("--frames", type=float, nargs="+", default=[0.1, 0.45],
                    help="where in each recording (fractions of its length)")
    ap.add_argument("--width", type=int, default=620, help="width of each panel, px")
    ap.add_argument("--out", type=Path, default=Path("docs/images/real_masks.png"))
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        ws = Workspace(Path(tmp) / "ws")
        for path in args.paths:
            res = autolabel_recording(ws, path, AutolabelConfig())
            row = ws.store.find_recording(res.recording)
            rec = ws.open_recording(row.id)
            g = res.geometry
            print(f"{row.name}: {res.labelled} labelled, {res.failed} failed, IoU vs ground "
                  f"truth {res.median_iou_vs_ground_truth}; camera {g['height_m']:.2f} m, "
                  f"pitch {g['pitch_deg']:.1f} deg ({g['source']['height_m']})")
            rows.append(np.hstack([panel(ws, row, rec, int(f * (len(rec) - 1)), args.width)
                                   for f in args.frames]))
        ws.store.close()
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 4), (0, width - r.shape[1]), (0, 0)), constant_values=255)
            for r in rows]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), cv2.cvtColor(np.vstack(rows), cv2.COLOR_RGB2BGR))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

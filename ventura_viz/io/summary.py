"""What `ventura-viz info` reports about a recording."""

from __future__ import annotations

from typing import Any

from ventura_viz.io.recording import Recording
from ventura_viz.vocab import GROUND_TRUTH_TASK_TOPIC, ROLLOUT_OUTCOME_TOPIC



def summarise(rec: Recording, *, verify: bool = False) -> dict[str, Any]:
    """A JSON-ready summary. With `verify`, every frame is decoded and failures counted."""
    width, height = rec.image_size
    info: dict[str, Any] = {
        "path": str(rec.source),
        "format": rec.format,
        "frames": len(rec),
        "duration_s": round(rec.duration_s, 3),
        "fps": round(rec.fps, 3),
        "width": width,
        "height": height,
        "has_intrinsics": rec.intrinsics is not None,
        "has_poses": rec.has_poses,
        "image_topic": rec.metadata.get("image_topic"),
        "pose_topic": rec.metadata.get("pose_topic"),
        "camera_info_topic": rec.metadata.get("camera_info_topic"),
        "path_length_m": round(rec.path_length_m, 3),
        "topics": rec.metadata.get("topics", {}),
        "ground_truth": sorted(t for t in list(rec.channels) + list(rec.texts)
                               if t.startswith("/ground_truth")),
        "warnings": list(rec.metadata.get("warnings", [])),
    }
    if rec.intrinsics is not None:
        info["intrinsics"] = {"fx": rec.intrinsics.fx, "fy": rec.intrinsics.fy,
                              "cx": rec.intrinsics.cx, "cy": rec.intrinsics.cy}
    task = rec.text_at(GROUND_TRUTH_TASK_TOPIC, 0) if rec.texts else None
    if task is not None:
        import json

        try:
            info["task"] = json.loads(task)
        except ValueError:
            info["task"] = task
    outcome = rec.text_at(ROLLOUT_OUTCOME_TOPIC, 0) if rec.texts else None
    if outcome is not None:  # a closed-loop rollout
        import json

        try:
            info["rollout"] = json.loads(outcome)
        except ValueError:
            info["rollout"] = outcome
    if verify:
        failed = [i for i in range(len(rec)) if not _decodes(rec, i)]
        info["decode_failures"] = len(failed)
        info["failed_frames"] = failed[:100]
    return info


def _decodes(rec: Recording, index: int) -> bool:
    from ventura_viz.errors import FrameDecodeError

    try:
        rec.frame(index)
        return True
    except FrameDecodeError:
        return False


def format_summary(info: dict[str, Any]) -> str:
    lines = [f"{info['path']}",
             f"  format        {info['format']}",
             f"  frames        {info['frames']}  ({info['duration_s']:.2f} s at "
             f"{info['fps']:.2f} fps)",
             f"  image         {info['width']} x {info['height']}"
             + (f"  on {info['image_topic']}" if info["image_topic"] else ""),
             f"  intrinsics    " + (
                 "fx={fx:.1f} fy={fy:.1f} cx={cx:.1f} cy={cy:.1f}".format(**info["intrinsics"])
                 + (f"  on {info['camera_info_topic']}" if info["camera_info_topic"] else "")
                 if info["has_intrinsics"] else "none"),
             f"  poses         " + (f"{info['path_length_m']:.2f} m travelled"
                                    + (f"  on {info['pose_topic']}" if info["pose_topic"] else "")
                                    if info["has_poses"] else "none")]
    if info["ground_truth"]:
        lines.append(f"  ground truth  {', '.join(info['ground_truth'])}")
    if "task" in info and isinstance(info["task"], dict):
        t = info["task"]
        lines.append(f"  task          {t.get('task_type')}: \"{t.get('caption')}\"")
    if isinstance(info.get("rollout"), dict):
        r = info["rollout"]
        lines.append(f"  rollout       {r.get('condition')}: "
                     f"{'success' if r.get('success') else 'failed'} ({r.get('end')}, "
                     f"{r.get('time_s')} s, {r.get('path_length_m')} m driven"
                     + (f"; {r['reason']}" if r.get("reason") else "") + ")")
    if info["topics"]:
        lines.append("  topics")
        for topic, t in info["topics"].items():
            lines.append(f"    {topic:<32} {t['type']:<36} {t['count']:>7}")
    if "decode_failures" in info:
        lines.append(f"  decode        {info['decode_failures']} frame(s) failed"
                     + (f": {info['failed_frames']}" if info["decode_failures"] else ""))
    for w in info["warnings"]:
        lines.append(f"  warning       {w}")
    return "\n".join(lines)

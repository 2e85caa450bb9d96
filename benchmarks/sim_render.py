"""Sample-world rendering speed: episode frames/s (RGB + depth + ground truth + MCAP write)."""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import emit, peak_rss_mb  # noqa: E402

from ventura_viz.sim.episode import EpisodeConfig, generate_episode  # noqa: E402


def fps(width: int, height: int, seed: int = 1) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        info = generate_episode(EpisodeConfig(seed=seed, task_type="object_goal", width=width,
                                              height=height), Path(tmp) / "ep.mcap")
        return info["frames"] / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    emit({"fps_320x240": round(fps(320, 240), 1), "fps_640x480": round(fps(640, 480), 1),
          "peak_rss_mb": round(peak_rss_mb(), 1)}, args)


if __name__ == "__main__":
    main()

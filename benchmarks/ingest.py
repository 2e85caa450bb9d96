"""Ingest speed: decoding frames through `Recording` against bare cv2.imdecode of the same bytes.

Generates an MCAP of 2000 JPEG frames at 640x480 in a temp folder, then measures in one run:
sequential decode fps through Recording, raw `cv2.imdecode` fps of the identical JPEG bytes,
their ratio (target >= 0.8), random-access latency p50 (target <= 5 ms), peak RSS.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import emit, peak_rss_mb  # noqa: E402

from ventura_viz.io import open_recording  # noqa: E402
from ventura_viz.io.codecs import encode_jpeg  # noqa: E402
from ventura_viz.io.mcap_writer import Ros2McapWriter  # noqa: E402


def make_mcap(path: Path, n: int, w: int, h: int) -> list[bytes]:
    rng = np.random.default_rng(0)
    coarse = rng.uniform(0, 255, (h // 16, w // 16, 3)).astype(np.float32)
    base = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    jpegs = []
    with Ros2McapWriter(path) as wr:
        for i in range(n):
            img = np.clip(np.roll(base, i * 3, axis=1) + rng.normal(0, 8, base.shape), 0, 255)
            data = encode_jpeg(img.astype(np.uint8), 90)
            jpegs.append(data)
            wr.compressed_image("/camera/image/compressed", i * 100_000_000, data)
    return jpegs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--frames", type=int, default=2000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        jpegs = make_mcap(path, args.frames, 640, 480)

        t0 = time.perf_counter()
        for data in jpegs:
            cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR),
                         cv2.COLOR_BGR2RGB)
        raw_fps = len(jpegs) / (time.perf_counter() - t0)

        t0 = time.perf_counter()
        rec = open_recording(path)
        open_s = time.perf_counter() - t0
        rec._cache.clear()
        t0 = time.perf_counter()
        for i in range(len(rec)):
            rec.frame(i)
        rec_fps = len(rec) / (time.perf_counter() - t0)

        rng = np.random.default_rng(1)
        lat = []
        for i in rng.integers(0, len(rec), 200):
            rec._cache.clear()
            t0 = time.perf_counter()
            rec.frame(int(i))
            lat.append((time.perf_counter() - t0) * 1000)
        emit({"frames": len(rec), "open_s": round(open_s, 3),
              "recording_fps": round(rec_fps, 1), "raw_decode_fps": round(raw_fps, 1),
              "ratio_sequential": round(rec_fps / raw_fps, 3),
              "random_access_p50_ms": round(float(np.median(lat)), 3),
              "random_access_p95_ms": round(float(np.percentile(lat, 95)), 3),
              "peak_rss_mb": round(peak_rss_mb(), 1)}, args)


if __name__ == "__main__":
    main()

"""App scrub latency in headless Chromium, and app memory after scrubbing a long recording.

Median time from moving the frame slider (one arrow-key step) to the new frame being on screen
(the app sends the image and the frame label in one atomic update; we wait for the label in the
DOM, checked every animation frame), at 320x240 and 1280x720 sample-world recordings (auto-
labelled, so crumbs and masks are drawn too). Then a 10 000-frame recording is scrubbed end to
end (every 25th frame) and the app's resident memory is read before and after.
Keys: scrub_p50_ms_320 (target <= 100), scrub_p50_ms_1280 (target <= 200), rss_mb_before,
rss_mb_after_long_scrub, long_frames.

Baseline measured in the same run: a bare viser app whose slider only swaps an image of the same
size and a label (`floor_p50_ms_*`). Headless Chromium renders WebGL in software here, so that
floor grows with the viewport; `ratio_to_floor_*` is the app's own cost relative to it (target
<= 1.1). The app and the floor are measured in alternating rounds of `--round` steps, both pages
open, so a slow spell of the machine hits both alike.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "apps"))
sys.path.insert(0, str(Path(__file__).parent))
from _common import emit  # noqa: E402
from browser import chromium, running_app, wait_shown  # noqa: E402


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def scrub_latency(page, steps: int, start: int = 0) -> list[float]:
    slider = page.get_by_role("slider").first
    slider.focus()
    lat = []
    for k in range(start + 1, start + steps + 1):
        t0 = time.perf_counter()
        page.keyboard.press("ArrowRight")
        wait_shown(page, f"frame {k} /")
        lat.append((time.perf_counter() - t0) * 1000)
    return lat


@contextlib.contextmanager
def floor_app(width: int, height: int, frames: int):
    """A bare viser app: slider -> new image + label. Yields its URL."""
    import viser

    from browser import free_port

    port = free_port()
    with contextlib.redirect_stdout(sys.stderr):  # viser prints a banner: keep stdout JSON-only
        server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    rng = np.random.default_rng(0)
    img = (rng.random((height, width, 3)) * 255).astype(np.uint8)

    def connect(client) -> None:
        slider = client.gui.add_slider("Frame", 0, frames, 1, 0)
        label = client.gui.add_text("Shown", "frame 0 /", disabled=True)

        @slider.on_update
        def _(_event) -> None:
            with client.atomic():
                client.scene.add_image("/canvas", np.roll(img, int(slider.value) * 3, 1),
                                       4.0, 3.0, format="jpeg", jpeg_quality=88)
                label.value = f"frame {int(slider.value)} /"

    server.on_client_connect(connect)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        with contextlib.redirect_stdout(sys.stderr):
            server.stop()


def interleaved(app_page, floor_page, steps: int, round_steps: int) -> tuple[list, list]:
    """Latencies of the app and the floor, measured in alternating rounds."""
    app, floor = [], []
    done = 0
    while done < steps:
        n = min(round_steps, steps - done)
        app += scrub_latency(app_page, n, start=done)
        floor += scrub_latency(floor_page, n, start=done)
        done += n
    return app, floor


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--round", type=int, default=10, help="steps per alternating round")
    ap.add_argument("--long-frames", type=int, default=10_000)
    ap.add_argument("--viewport", default="1280x720", help="browser viewport WxH")
    args = ap.parse_args()
    from autolabel_speed import make_long

    from ventura_viz.jobs.autolabel import AutolabelConfig, autolabel_recording
    from ventura_viz.sim.episode import EpisodeConfig, generate_episode
    from ventura_viz.store import Workspace

    vw, vh = map(int, args.viewport.split("x"))
    viewport = {"width": vw, "height": vh}
    result = {"viewport": args.viewport}
    with tempfile.TemporaryDirectory() as tmp, chromium() as browser:
        for w, h in ((320, 240), (1280, 720)):
            ws = Workspace(Path(tmp) / f"ws{w}")
            ep = Path(tmp) / f"ep{w}.mcap"
            generate_episode(EpisodeConfig(seed=3, task_type="object_goal", width=w, height=h),
                             ep)
            autolabel_recording(ws, ep, AutolabelConfig())
            with running_app(ws.root) as (url, _), floor_app(w, h, args.steps + 5) as furl:
                page = browser.new_page(viewport=viewport)
                page.goto(url)
                wait_shown(page, "frame 0 /")
                fpage = browser.new_page(viewport=viewport)
                fpage.goto(furl)
                wait_shown(fpage, "frame 0 /")
                time.sleep(1.0)
                lat, flat = interleaved(page, fpage, args.steps, args.round)
                page.close()
                fpage.close()
            result[f"scrub_p50_ms_{w}"] = round(float(np.median(lat)), 1)
            result[f"scrub_p90_ms_{w}"] = round(float(np.percentile(lat, 90)), 1)
            floor = float(np.median(flat))
            result[f"floor_p50_ms_{w}"] = round(floor, 1)
            result[f"ratio_to_floor_{w}"] = round(result[f"scrub_p50_ms_{w}"] / floor, 3)
        long = Path(tmp) / "long.mcap"
        make_long(Path(tmp) / "ep320.mcap", long, args.long_frames)
        ws = Workspace(Path(tmp) / "wslong")
        with running_app(ws.root, str(long), "--no-autolabel") as (url, proc):
            page = browser.new_page(viewport=viewport)
            page.goto(url)
            wait_shown(page, "frame 0 /")
            result["rss_mb_before"] = round(rss_mb(proc.pid), 1)
            box = page.locator("label:visible", has_text="Frame").first.locator(
                "xpath=following::input[not(@type='hidden')][1]")
            for f in range(25, args.long_frames, 25):
                box.fill(str(f))
                box.press("Enter")
                wait_shown(page, f"frame {f} /")
            result["rss_mb_after_long_scrub"] = round(rss_mb(proc.pid), 1)
            result["long_frames"] = args.long_frames
    result.update(target_scrub_p50_ms_320=100, target_scrub_p50_ms_1280=200,
                  target_ratio_to_floor=1.1)
    emit(result, args)


if __name__ == "__main__":
    main()

"""Playback: frame slider, step, play/pause at a chosen speed, jump to the next unreviewed or
failed frame."""

from __future__ import annotations

import threading
import time

import numpy as np

from ventura_viz.app.panels import Panel

SPEEDS = ("0.25x", "0.5x", "1x", "2x", "4x")


class PlaybackPanel(Panel):
    def __init__(self, session, gui):
        super().__init__(session, gui)
        with gui.add_folder("Playback"):
            self.slider = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0,
                                         hint="drag to scrub")
            buttons = gui.add_button_group("Step", ("◀ Prev", "Next ▶"))
            self.play = gui.add_button("Play", icon="player-play")
            self.speed = gui.add_dropdown("Speed", SPEEDS, initial_value="1x")
            self.next_unreviewed = gui.add_button("Next unreviewed frame")
            self.next_failed = gui.add_button("Next failed auto label")
        self._setting = False
        self._playing = False
        self.slider.on_update(lambda _: self._from_slider())
        buttons.on_click(lambda e: self.step(-1 if e.target.value.startswith("◀") else 1))
        self.play.on_click(lambda _: self.toggle())
        self.next_unreviewed.on_click(lambda _: self.jump(
            lambda f: self.s.status[f] == "unreviewed", "unreviewed"))
        self.next_failed.on_click(lambda _: self.jump(
            lambda f: not self.s.mask_table.get("auto", {}).get(f, {"success": True})["success"],
            "failed"))

    def _from_slider(self) -> None:
        if not self._setting:
            self.s.show_frame(int(self.slider.value))

    def step(self, d: int) -> None:
        self.s.show_frame(self.s.frame + d)

    def jump(self, predicate, what: str) -> None:
        n = len(self.s.rec)
        for k in range(1, n + 1):
            f = (self.s.frame + k) % n
            if predicate(f):
                self.s.show_frame(f)
                return
        self.s.notify("Nothing found", f"No {what} frame in this recording.")

    def toggle(self) -> None:
        self._playing = not self._playing
        self.play.label = "Pause" if self._playing else "Play"
        if self._playing:
            threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        while self._playing and not self.s.closed and self.s.rec is not None:
            speed = float(self.speed.value.rstrip("x"))
            period = 1.0 / max(self.s.rec.fps or 10.0, 1.0) / speed
            t0 = time.perf_counter()
            if self.s.frame >= len(self.s.rec) - 1:
                self.toggle()
                break
            self.s.show_frame(self.s.frame + 1)
            time.sleep(max(0.0, period - (time.perf_counter() - t0)))

    def on_recording(self) -> None:
        self._setting = True
        self.slider.max = max(1, len(self.s.rec) - 1)
        self.slider.value = 0
        self._setting = False

    def on_frame(self) -> None:
        if int(self.slider.value) != self.s.frame:
            self._setting = True
            self.slider.value = self.s.frame
            self._setting = False

"""Playback: the transport bar above the tabs (frame slider, back 10, step, play/pause,
forward 10), visible whatever the tab; in the Browse tab the speed and the jumps to the next
failed or unreviewed frame."""

from __future__ import annotations

import threading
import time

from ventura_viz.app.panels import Panel

SPEEDS = ("0.25x", "0.5x", "1x", "2x", "4x")
STEPS = ("−10", "◀", "Play", "▶", "+10")
STEP_BY = {"−10": -10, "◀": -1, "▶": 1, "+10": 10}


class PlaybackPanel(Panel):
    def __init__(self, session, gui):
        super().__init__(session, gui)
        self.slider = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0,
                                     hint="drag to scrub; ← → step, Shift+← → jump 10")
        self.buttons = gui.add_button_group("Transport", STEPS,
                                            hint="Space plays and pauses")
        self._setting = False
        self._playing = False
        self._slider_step = (0.0, 0)   # (time, frames moved) of the last slider-driven step
        self.speed = None
        self.slider.on_update(lambda _: self._from_slider())
        self.buttons.on_click(lambda e: self._button(e.target.value))

    def add_options(self, gui) -> None:
        """The Browse tab's part: speed and jumps."""
        with gui.add_folder("Playback"):
            self.speed = gui.add_dropdown("Speed", SPEEDS, initial_value="1x")
            self.next_unreviewed_btn = gui.add_button("Next unreviewed frame (U)")
            self.next_failed_btn = gui.add_button("Next failed frame (F)",
                                                  hint="failed auto labels not fixed yet")
        self.next_unreviewed_btn.on_click(lambda _: self.next_unreviewed())
        self.next_failed_btn.on_click(lambda _: self.next_failed())

    def _button(self, value: str) -> None:
        if value in STEP_BY:
            self.step(STEP_BY[value])
        else:
            self.toggle()

    def _from_slider(self) -> None:
        if not self._setting and int(self.slider.value) != self.s.frame:
            self._slider_step = (time.monotonic(), int(self.slider.value) - self.s.frame)
            self.s.show_frame(int(self.slider.value))

    def step(self, d: int) -> None:
        self.s.show_frame(self.s.frame + d)

    def key_step(self, d: int) -> None:
        """A step from the keyboard. With the slider focused the same arrow key also moves
        the slider (viser's hotkeys and the slider's own keys both see it): one press, one
        step."""
        at, moved = self._slider_step
        if moved == d and time.monotonic() - at < 0.35:
            self._slider_step = (0.0, 0)
            return
        self.step(d)

    def next_unreviewed(self) -> None:
        self.jump(lambda f: self.s.status[f] == "unreviewed", "unreviewed")

    def next_failed(self) -> None:
        # a failed auto label already fixed (edited or propagated) is not failed any more
        self.jump(self.s.is_failed, "failed (and not yet fixed)")

    def jump(self, predicate, what: str) -> None:
        if self.s.rec is None:
            return
        n = len(self.s.rec)
        for k in range(1, n + 1):
            f = (self.s.frame + k) % n
            if predicate(f):
                self.s.show_frame(f)
                return
        self.s.notify("Nothing found", f"No {what} frame in this recording.")

    def toggle(self) -> None:
        self._playing = not self._playing
        self.buttons.options = tuple("Pause" if o == "Play" and self._playing else
                                     ("Play" if o == "Pause" else o)
                                     for o in self.buttons.options)
        if self._playing:
            threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        while self._playing and not self.s.closed and self.s.rec is not None:
            speed = float((self.speed.value if self.speed else "1x").rstrip("x"))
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
        self.slider.value = self.s.frame
        self._setting = False

    def on_frame(self) -> None:
        if int(self.slider.value) != self.s.frame:
            self._setting = True
            self.slider.value = self.s.frame
            self._setting = False

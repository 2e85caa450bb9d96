"""Plan: type an instruction, run the planner on the current frame in the background, see the
likelihood heat map, the binary plan and the grounded waypoints next to the labelled path.
Runs are kept per frame and logged to the workspace's Rerun recording of planner runs."""

from __future__ import annotations

import threading
import time

from ventura_viz.app.panels import Panel, set_if_changed


class PlannerPanel(Panel):
    def __init__(self, session, gui):
        super().__init__(session, gui)
        with gui.add_folder("Planner"):
            self.prompt = gui.add_text("Instruction", "go to the orange traffic cone",
                                       hint="empty = task-agnostic")
            self.steps = gui.add_slider("Steps", 1, 20, 1, 4)
            self.guidance = gui.add_slider(
                "Guidance", 0.0, 8.0, 0.5,
                min(max(session.app.planner_default_guidance(), 0.0), 8.0))
            self.ensemble = gui.add_slider("Ensemble", 1, 8, 1, 1)
            self.seed = gui.add_number("Seed", 0, step=1)
            self.run = gui.add_button("Plan", icon="route", color="blue")
            self.progress = gui.add_progress_bar(0.0, visible=False)
            self.status = gui.add_text("Status", "", disabled=True)
            self.history = gui.add_dropdown("Runs on this frame", ["(none)"],
                                            initial_value="(none)")
        self.run.on_click(lambda _: self.start())
        self.history.on_update(lambda _: self._pick())
        self._busy = False

    def start(self) -> None:
        if self._busy or self.s.rec is None:
            return
        self._busy = True
        self.run.disabled = True
        self.progress.visible = True
        self.progress.value = 0.0
        self.status.value = "loading planner..."
        threading.Thread(target=self._plan, daemon=True).start()

    def _plan(self) -> None:
        from ventura_viz.errors import VenturaError

        s = self.s
        frame_index, row = s.frame, s.row
        try:
            pipe = s.app.planner()
            steps = int(self.steps.value)
            self.status.value = "planning..."

            def callback(step: int, total: int) -> None:
                self.progress.value = 100.0 * step / max(total, 1)

            t0 = time.perf_counter()
            out = pipe.plan(s.rec.frame(frame_index), self.prompt.value, num_steps=steps,
                            guidance=float(self.guidance.value),
                            ensemble=int(self.ensemble.value), seed=int(self.seed.value),
                            callback=callback)
            ms = (time.perf_counter() - t0) * 1000
            run = {"instruction": self.prompt.value, "image": s.rec.frame(frame_index),
                   "likelihood": out.likelihood,
                   "mask": out.mask, "waypoints": out.waypoints, "ms": ms,
                   "steps": steps, "guidance": float(self.guidance.value)}
            s.plan_runs.setdefault((row.id, frame_index), []).append(run)
            s.app.log_plan_run(row, s.rec, frame_index, run, s.mount)
            self.status.value = f"planned in {ms:.0f} ms: \"{self.prompt.value}\""
            if s.frame == frame_index:
                s.redraw()
            self.on_frame()
        except VenturaError as exc:
            self.status.value = f"failed: {exc}"
            s.notify("Planner", str(exc), error=True)
        finally:
            self.progress.visible = False
            self.run.disabled = False
            self._busy = False

    def on_frame(self) -> None:
        s = self.s
        runs = s.plan_runs.get((s.row.id, s.frame), []) if s.row else []
        options = [f"{i + 1}: {r['instruction'] or '(task-agnostic)'}"[:60]
                   for i, r in enumerate(runs)] or ["(none)"]
        set_if_changed(self.history, tuple(options), "options")
        set_if_changed(self.history, options[-1])

    def _pick(self) -> None:
        s = self.s
        runs = s.plan_runs.get((s.row.id, s.frame), []) if s.row else []
        if not runs or self.history.value == "(none)":
            return
        k = int(self.history.value.split(":")[0]) - 1
        if 0 <= k < len(runs) - 1:
            runs.append(runs.pop(k))  # the chosen run is drawn (last = shown)
            s.redraw()

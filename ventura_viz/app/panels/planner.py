"""Plan: type an instruction, run the planner on the current frame in the background, see the
likelihood heat map, the binary plan and the grounded waypoints next to the labelled path.
Runs are kept per frame and logged to the workspace's Rerun recording of planner runs."""

from __future__ import annotations

import threading
import time

from ventura_viz.app.panels import Panel, set_if_changed


def model_extra_missing() -> str | None:
    """The first package of the `model` extra that is not installed, or None."""
    import importlib.util

    for name in ("torch", "diffusers", "transformers"):
        try:
            if importlib.util.find_spec(name) is None:
                return name
        except (ImportError, ValueError):
            return name
    return None


class PlannerPanel(Panel):
    def __init__(self, session, gui):
        super().__init__(session, gui)
        missing = model_extra_missing()
        if missing is not None:  # the rest of the app works without the model extra
            gui.add_markdown(f"The planner needs the `model` extra (`{missing}` is not "
                             "installed): `pip install torch==2.13.0` then "
                             "`pip install 'ventura-viz[model]'`, and restart the app.")
            self._busy, self.history = True, None
            return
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
        s = self.s
        if self._busy or s.rec is None:
            return
        # What the run is: fixed now, whatever is typed or moved while it runs.
        request = {"instruction": str(self.prompt.value), "steps": int(self.steps.value),
                   "guidance": float(self.guidance.value), "ensemble": int(self.ensemble.value),
                   "seed": int(self.seed.value), "frame": s.frame, "row": s.row, "rec": s.rec,
                   "mount": s.mount}
        self._busy = True
        self.run.disabled = True
        self.progress.visible = True
        self.progress.value = 0.0
        self.status.value = "loading planner..."
        threading.Thread(target=self._plan, args=(request,), daemon=True).start()

    def _plan(self, request: dict) -> None:
        from ventura_viz.errors import VenturaError

        s = self.s
        frame_index, row, rec = request["frame"], request["row"], request["rec"]
        try:
            pipe = s.app.planner()
            self.status.value = f"planning frame {frame_index}: \"{request['instruction']}\"..."

            def callback(step: int, total: int) -> None:
                self.progress.value = 100.0 * step / max(total, 1)

            image = rec.frame(frame_index)
            t0 = time.perf_counter()
            out = pipe.plan(image, request["instruction"], num_steps=request["steps"],
                            guidance=request["guidance"], ensemble=request["ensemble"],
                            seed=request["seed"], callback=callback)
            ms = (time.perf_counter() - t0) * 1000
            run = {"instruction": request["instruction"], "image": image,
                   "likelihood": out.likelihood, "mask": out.mask, "waypoints": out.waypoints,
                   "ms": ms, "steps": request["steps"], "guidance": request["guidance"],
                   "ensemble": request["ensemble"], "seed": request["seed"]}
            s.app.log_plan_run(row, rec, frame_index, run, request["mount"])
            s.selected_run.pop((row.id, frame_index), None)  # show the newest
            self.status.value = (f"planned frame {frame_index} in {ms:.0f} ms: "
                                 f"\"{request['instruction']}\"")
            s.store_changed()
        except VenturaError as exc:
            self.status.value = f"failed: {exc}"
            s.notify("Planner", str(exc), error=True)
        finally:
            self.progress.visible = False
            self.run.disabled = False
            self._busy = False

    def _label(self, run: dict) -> str:
        return (f"#{run['id']}: {run['instruction'] or '(task-agnostic)'}"[:48]
                + f" (g {run['settings'].get('guidance', '?')})")

    def on_frame(self) -> None:
        if self.history is None:
            return
        s = self.s
        runs = s.runs_at(s.frame) if s.row else []
        options = [self._label(r) for r in runs] or ["(none)"]
        shown = s.shown_run(s.frame)
        set_if_changed(self.history, tuple(options), "options")
        set_if_changed(self.history, self._label(shown) if shown else options[-1])

    def _pick(self) -> None:
        s = self.s
        if s.row is None or self.history.value == "(none)":
            return
        run_id = int(self.history.value.split(":")[0].lstrip("#"))
        shown = s.shown_run(s.frame)
        if shown is None or shown["id"] != run_id:
            s.selected_run[(s.row.id, s.frame)] = run_id
            s.redraw()

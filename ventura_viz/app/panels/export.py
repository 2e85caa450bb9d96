"""Export: filters, format and split; runs in the background with progress; refuses an empty
export with a clear message. Exports go under the workspace's exports/ folder."""

from __future__ import annotations

import threading
import time

from ventura_viz.app.panels import Panel
from ventura_viz.datasets.schema import FORMATS
from ventura_viz.errors import VenturaError


class ExportPanel(Panel):
    def __init__(self, session, gui):
        super().__init__(session, gui)
        with gui.add_folder("Export dataset"):
            self.name = gui.add_text("Name", time.strftime("export-%Y%m%d-%H%M%S"),
                                     hint="folder inside the workspace's exports/")
            self.format = gui.add_dropdown("Format", FORMATS,
                                           initial_value="ventura")
            self.accepted = gui.add_checkbox("Accepted frames", True)
            self.unreviewed = gui.add_checkbox("Unreviewed frames", False)
            self.tasks = gui.add_text("Task types", "", hint="comma-separated; empty = all")
            self.split = gui.add_vector3("Split train/val/test", (0.8, 0.1, 0.1), step=0.05)
            self.seed = gui.add_number("Split seed", 0, step=1)
            self.min_area = gui.add_number("Min mask area", 0.0, min=0.0, max=1.0, step=0.01,
                                           hint="leave out frames whose mask covers less of "
                                                "the image than this share (0: keep every "
                                                "frame; e.g. 0.01 drops empty masks)")
            self.overwrite = gui.add_checkbox("Overwrite existing", False)
            self.run = gui.add_button("Export", icon="download", color="blue")
            self.progress = gui.add_progress_bar(0.0, visible=False)
            self.result = gui.add_text("Result", "", disabled=True, multiline=True)
        self.run.on_click(lambda _: self.start())
        self._busy = False

    def start(self) -> None:
        if self._busy:
            return
        self._busy = True
        self.run.disabled = True
        self.progress.visible = True
        self.progress.value = 0.0
        self.result.value = "exporting..."
        threading.Thread(target=self._export, daemon=True).start()

    def _export(self) -> None:
        from ventura_viz.datasets.export import ExportOptions, export_dataset

        s = self.s
        try:
            name = self.name.value.strip() or "export"
            if "\0" in name:
                raise VenturaError("the export name contains a NUL character")
            out = s.ws.inside(name, s.ws.exports_dir)
            statuses = tuple(st for st, box in (("accepted", self.accepted),
                                                ("unreviewed", self.unreviewed)) if box.value)
            if not statuses:
                raise VenturaError("choose at least one review status to export")
            tasks = tuple(t.strip() for t in self.tasks.value.split(",") if t.strip()) or None
            opts = ExportOptions(format=self.format.value, statuses=statuses, task_types=tasks,
                                 fractions=tuple(float(x) for x in self.split.value),
                                 seed=int(self.seed.value),
                                 min_mask_area=float(self.min_area.value))

            def on_progress(done: int, total: int) -> None:
                self.progress.value = 100.0 * done / max(total, 1)

            res = export_dataset(s.ws, out, opts, overwrite=self.overwrite.value,
                                 on_progress=on_progress)
            splits = ", ".join(f"{k} {v}" for k, v in sorted(res.counts["split"].items()))
            lines = [f"{res.samples} samples in {res.path}", splits]
            lines += [f"left out {n} frame(s) {why}" for why, n in sorted(res.left_out.items())]
            lines += res.notes
            self.result.value = "\n".join(lines)
            s.notify("Export finished", f"{res.samples} samples"
                     + (f"; {sum(res.left_out.values())} frames left out"
                        if res.left_out else ""))
        except Exception as exc:  # every failure reaches the user, expected or not
            from ventura_viz.errors import describe_os_error

            text = describe_os_error(exc) if isinstance(exc, OSError) else str(exc)
            self.result.value = f"failed: {text}"
            s.notify("Export failed", text, error=True)
            if not isinstance(exc, (VenturaError, OSError, ValueError)):
                raise
        finally:
            self.progress.value = 100.0
            self.progress.visible = False
            self.run.disabled = False
            self._busy = False

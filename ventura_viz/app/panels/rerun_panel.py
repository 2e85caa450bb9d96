"""Rerun: write the current recording with all labels to an .rrd in the workspace, and serve
the Rerun web viewer bundled with rerun-sdk on loopback to open it."""

from __future__ import annotations

import threading
from pathlib import Path

from ventura_viz.app.panels import Panel


class RerunPanel(Panel):
    def __init__(self, session, gui):
        super().__init__(session, gui)
        with gui.add_folder("Rerun"):
            self.write = gui.add_button("Write .rrd", icon="file-export")
            self.progress = gui.add_progress_bar(0.0, visible=False)
            self.open = gui.add_button("Open in Rerun web viewer", icon="external-link",
                                       disabled=True)
            self.path = gui.add_text("File", "", disabled=True)
            self.url = gui.add_text("Viewer URL", "", disabled=True,
                                    hint="served on 127.0.0.1 only")
        self.write.on_click(lambda _: self.start())
        self.open.on_click(session.guarded(lambda _: self.serve()))
        self._last: Path | None = None

    def start(self) -> None:
        self.write.disabled = True
        self.progress.visible = True
        threading.Thread(target=self._write, daemon=True).start()

    def _write(self) -> None:
        from ventura_viz.rerun_log import log_recording

        s = self.s
        try:
            out = s.ws.rerun_dir / f"{s.row.file_stem}.rrd"
            self.progress.value = 10.0
            log_recording(s.rec, out, store=s.store, recording_id=s.row.id)
            self._last = out
            self.path.value = str(out)
            self.open.disabled = False
            s.notify("Rerun", f"wrote {out.name}")
        except Exception as exc:  # report, keep the app alive
            s.notify("Rerun failed", str(exc), error=True)
        finally:
            self.progress.visible = False
            self.write.disabled = False

    def serve(self) -> None:
        if self._last is None:
            return
        viewer = self.s.app.rerun_viewer()
        self.url.value = viewer.url_for(self._last)
        self.s.notify("Rerun viewer", f"open {self.url.value}")

"""Rerun: write the open recording with all its labels to an .rrd and open it in rerun-sdk's
own web viewer on 127.0.0.1: as a link, or embedded in a floating window of the app. The
viewer is opened on the recording's data (its `?url=http://.../NAME.rrd`, served by the app),
never on Rerun's empty welcome page."""

from __future__ import annotations

import html
import threading
from pathlib import Path

from ventura_viz.app.panels import Panel


def ssh_destination(host: str) -> str:
    """The app's bind address as an SSH destination: a wildcard says nothing of the machine."""
    return "APP-MACHINE" if host in ("0.0.0.0", "::", "") else host


class RerunPanel(Panel):
    def __init__(self, session, gui):
        super().__init__(session, gui)
        with gui.add_folder("Rerun"):
            self.write = gui.add_button("Write .rrd and open the viewer", icon="file-export",
                                        hint="frames, crumbs, masks (auto, edited, "
                                             "propagated, ground truth), waypoints, quality")
            self.progress = gui.add_progress_bar(0.0, visible=False)
            self.embed = gui.add_checkbox("Show the viewer in the app", False,
                                          hint="a floating window you can move and dock")
            self.path = gui.add_text("File", "", disabled=True)
            self.link = gui.add_markdown("")
        self.write.on_click(lambda _: self.start())
        self.embed.on_update(session.guarded(lambda _: self._embed()))
        self._last: Path | None = None
        self._url: str | None = None
        self._window = None

    def start(self) -> None:
        self.write.disabled = True
        self.progress.visible = True
        self.progress.value = 0.0
        threading.Thread(target=self._write, daemon=True).start()

    def _write(self) -> None:
        from ventura_viz.rerun_log import log_recording

        s = self.s
        try:
            row, rec = s.row, s.rec
            out = s.ws.rerun_dir / f"{row.file_stem}.rrd"

            def progress(done: int, total: int) -> None:
                self.progress.value = 100.0 * done / max(total, 1)

            log_recording(rec, out, store=s.store, recording_id=row.id, on_progress=progress)
            if s.row is None or s.row.id != row.id:   # another recording was opened meanwhile
                s.notify("Rerun", f"wrote {out.name} (of {row.file_stem}, open it again to "
                                  "view it here)")
                return
            self._last = out
            self.path.value = str(out)
            self.serve()
            s.notify("Rerun", f"wrote {out.name}: open it with the link under Rerun, "
                              f"or tick \"Show the viewer in the app\"")
        except Exception as exc:  # report, keep the app alive
            s.notify("Rerun failed", str(exc), error=True)
        finally:
            self.progress.visible = False
            self.write.disabled = False

    def on_recording(self) -> None:
        """The file, the link and an embedded viewer were the last recording's: show this
        one's .rrd where one was written, else nothing."""
        self._last = self._url = None
        self.path.value = ""
        self.link.content = ""
        if self._window is not None:
            self._window.remove()
            self._window = None
        if self.embed.value:
            self._embed(quiet=True)

    def serve(self) -> None:
        if self._last is None:
            return
        viewer = self.s.app.rerun_viewer()
        self._url = viewer.url_for(self._last)
        self.link.content = (f"[Open the Rerun viewer]({self._url}) (served on 127.0.0.1; "
                             "the camera with every label, crumbs in 3D, the quality plot)")
        from ventura_viz.app.access import is_loopback

        if not is_loopback(self.s.app.host):
            # The viewer and its files stay on the app machine's loopback (they have no
            # token): a browser elsewhere reaches them through an SSH tunnel of both ports.
            forwards = " ".join(f"-L {p}:127.0.0.1:{p}" for p in viewer.ports)
            self.link.content += ("\n\nFrom another machine the link works once both its "
                                  "ports are forwarded to the app's machine: "
                                  f"`ssh {forwards} USER@{ssh_destination(self.s.app.host)}`")
        if self.embed.value:
            self._embed()

    def _embed(self, quiet: bool = False) -> None:
        gui = self.s.client.gui
        if self._window is not None:
            self._window.remove()
            self._window = None
        if not self.embed.value:
            return
        if self._url is None:
            # One written before (by another tab, an earlier run of the app, `log`): show it
            done = self.s.ws.rerun_dir / f"{self.s.row.file_stem}.rrd" \
                if self.s.row is not None else None
            if done is None or not done.is_file():
                if quiet:
                    self.link.content = "No .rrd of this recording yet: write it above."
                else:
                    self.s.notify("Rerun", "Write the .rrd first.")
                return
            import time

            self._last = done
            self.path.value = str(done)
            self.s.notify("Rerun", f"showing {done.name} as written at "
                          f"{time.strftime('%H:%M', time.localtime(done.stat().st_mtime))}; "
                          "write it again for the labels as they are now")
            self.serve()   # embeds it
            return
        self._window = gui.add_panel()
        with self._window.add_tab("Rerun", icon="eye"):
            gui.add_html(f"<iframe src='{html.escape(self._url, quote=True)}' "
                         "style='width:100%;height:560px;border:0'></iframe>")
        self._window.float()
        self._window.set_width(820)

"""Keeping a tab in step with the store and the app's jobs, once a second.

The store is polled by SQLite's `PRAGMA data_version` on the watcher's own connection: it
changes with every commit of any other connection (another tab, a CLI job, another process),
so nothing is decoded to find out, and no change is missed (two undos in a row are two
changes)."""

from __future__ import annotations

import threading
import time
from typing import Callable


class StoreWatcher:
    def __init__(self, store, *, on_change: Callable[[], None], on_tick: Callable[[], None],
                 is_closed: Callable[[], bool], period_s: float = 1.0, name: str = "watch"):
        self.store, self.on_change, self.on_tick = store, on_change, on_tick
        self.is_closed, self.period_s = is_closed, period_s
        threading.Thread(target=self._run, daemon=True, name=name).start()

    def _run(self) -> None:
        version = None
        while not self.is_closed():
            time.sleep(self.period_s)
            try:
                self.on_tick()
            except Exception:  # the tab is closing
                pass
            try:
                now = self.store.data_version()
            except Exception:  # the store is busy or closing; try again next tick
                continue
            if version is not None and now != version:
                try:
                    self.on_change()
                except Exception:  # a tab that closed meanwhile
                    pass
            version = now

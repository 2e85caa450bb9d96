"""App panels. Each builds its widgets in the tab it is given and reacts to the session."""


class Panel:
    def __init__(self, session, gui):
        self.s, self.gui = session, gui

    def on_recording(self) -> None:
        """A recording was opened."""

    def on_frame(self) -> None:
        """The frame changed, or the store did."""


def set_if_changed(handle, value, attr: str = "value") -> None:
    """Assign a widget property only when it changes: every assignment is a message to the
    browser and a re-render there, which is what scrubbing latency is made of."""
    if getattr(handle, attr) != value:
        setattr(handle, attr, value)


def escape_markdown(text: str) -> str:
    """Text shown inside markdown must stay text: escape markup and HTML."""
    out = str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    for ch in "\\`*_{}[]()#+-.!|~":
        out = out.replace(ch, "\\" + ch)
    return out

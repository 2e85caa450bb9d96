"""Keyboard shortcuts: one table, registered per tab through viser's command palette
(`gui.add_command`, also reachable with Ctrl+K) and shown in the help overlay (H) and README.

viser's viewer moves its camera with W A S D Q E and orbits with the arrow keys whatever else
they do, so no shortcut uses those letters, and the canvas undoes any orbit at once (see
`canvas.Canvas.keep_flat`).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Hotkey:
    action: str            # Session method name (`hotkey_<action>`)
    label: str
    key: str               # viser HotkeyKey
    modifier: str | None = None
    group: str = "Frames"

    @property
    def keys(self) -> str:
        names = {"arrowleft": "←", "arrowright": "→", "arrowup": "↑", "arrowdown": "↓",
                 "space": "Space", "enter": "Enter", "escape": "Esc", "backspace": "Backspace",
                 "home": "Home", "pageup": "PgUp", "pagedown": "PgDn", "delete": "Delete"}
        key = names.get(self.key, self.key.upper())
        mods = {"shift": "Shift", "cmd/ctrl": "Ctrl", "cmd/ctrl+shift": "Ctrl+Shift"}
        return f"{mods[self.modifier]}+{key}" if self.modifier else key


HOTKEYS: tuple[Hotkey, ...] = (
    Hotkey("prev", "Previous frame", "arrowleft"),
    Hotkey("next", "Next frame", "arrowright"),
    Hotkey("back10", "Back 10 frames", "arrowleft", "shift"),
    Hotkey("forward10", "Forward 10 frames", "arrowright", "shift"),
    Hotkey("play", "Play / pause", "space"),
    Hotkey("next_failed", "Next failed frame (not fixed yet)", "F"),
    Hotkey("next_unreviewed", "Next unreviewed frame", "U"),
    Hotkey("accept", "Accept frame and go on", "Y", group="Review"),
    Hotkey("reject", "Reject frame and go on", "N", group="Review"),
    Hotkey("accept_propagated", "Accept the propagated run this frame is in", "Y", "shift",
           group="Review"),
    Hotkey("undo", "Undo", "Z", "cmd/ctrl", group="Review"),
    Hotkey("redo", "Redo", "Z", "cmd/ctrl+shift", group="Review"),
    Hotkey("add_polygon", "Start an add polygon", "P", group="Mask"),
    Hotkey("subtract_polygon", "Start a subtract polygon", "O", group="Mask"),
    Hotkey("apply_polygon", "Apply the polygon (then carry it on)", "enter", group="Mask"),
    Hotkey("cancel_tool", "Cancel the tool", "escape", group="Mask"),
    Hotkey("undo_vertex", "Remove the last vertex", "backspace", group="Mask"),
    Hotkey("propagate", "Carry this keyframe's mask on again", "G", group="Mask"),
    Hotkey("reset_mask", "Reset this frame to the auto mask", "T", group="Mask"),
    Hotkey("toggle_tracks", "Show / hide breadcrumbs", "1", group="View"),
    Hotkey("toggle_auto_mask", "Show / hide the auto mask", "2", group="View"),
    Hotkey("toggle_edited_mask", "Show / hide edited and propagated masks", "3", group="View"),
    Hotkey("toggle_ground_truth", "Show / hide the ground truth", "4", group="View"),
    Hotkey("toggle_waypoints", "Show / hide waypoints", "5", group="View"),
    Hotkey("toggle_plan", "Show / hide the planner output", "6", group="View"),
    Hotkey("fit_view", "Fit the image to the window", "home", group="View"),
    Hotkey("help", "Show this help", "H", group="View"),
)


def register(session) -> list:
    """Add every shortcut to this tab's command palette, each calling
    `session.hotkey(action)`."""
    handles = []
    for hk in HOTKEYS:
        handle = session.client.gui.add_command(hk.label, hotkey=hk.key, modifier=hk.modifier,
                                                description=hk.keys)
        handle.on_trigger(lambda _e, a=hk.action: session.hotkey(a))
        handles.append(handle)
    return handles


MOUSE = (("click the image", "add a polygon vertex (with a polygon tool on)"),
         ("drag a vertex", "move it"),
         ("drag the image, or right-drag", "pan"),
         ("wheel", "zoom (towards the middle of the view)"),
         ("Ctrl+click / Ctrl+Shift+click", "zoom in / out at that point"),
         ("Shift+drag", "rectangle (erase, delete crumbs tools)"),
         ("click the strip under the image", "go to that frame"),
         ("Ctrl+K", "command palette: every action by name"))


def help_html() -> str:
    """The help overlay: keys by group, then the mouse; small enough for one screen."""
    rows = []
    for group in dict.fromkeys(h.group for h in HOTKEYS):
        rows.append(("", group))
        rows += [(h.keys, h.label) for h in HOTKEYS if h.group == group]
    rows += [("", "Mouse")] + list(MOUSE)
    cells = "".join(
        f"<tr><td style='padding:0 8px 0 0;white-space:nowrap;vertical-align:top'>"
        f"<b>{k}</b></td><td style='padding:0'>{v}</td></tr>" if k else
        f"<tr><td colspan=2 style='padding-top:5px;color:#555'><b>{v.upper()}</b></td></tr>"
        for k, v in rows)
    return (f"<table style='border-collapse:collapse;font-size:0.72em;line-height:1.25'>"
            f"{cells}</table>")

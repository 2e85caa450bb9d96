"""Layers: what the canvas and the 3D map show."""

from __future__ import annotations

from ventura_viz.app.panels import Panel


class LayersPanel(Panel):
    def __init__(self, session, gui):
        super().__init__(session, gui)
        L = session.layers
        with gui.add_folder("Layers"):
            self.boxes = {
                "tracks": gui.add_checkbox("Breadcrumb tracks", L.tracks,
                                           hint="coloured by drop time: blue early, red late"),
                "auto_mask": gui.add_checkbox("Auto mask", L.auto_mask),
                "edited_mask": gui.add_checkbox("Edited mask", L.edited_mask),
                "ground_truth": gui.add_checkbox("Ground-truth mask", L.ground_truth),
                "waypoints": gui.add_checkbox("Waypoints", L.waypoints),
                "plan": gui.add_checkbox("Planner output", L.plan),
            }
            self.opacity = gui.add_slider("Mask opacity", 0.0, 1.0, 0.05, L.opacity["auto"])
            self.reset = gui.add_button("Reset view", icon="focus-centered")
        for name, box in self.boxes.items():
            box.on_update(lambda e, n=name: self._toggle(n, e.target.value))
        self.opacity.on_update(lambda e: self._opacity(e.target.value))
        self.reset.on_click(lambda _: session.reset_view())

    def _toggle(self, name: str, value: bool) -> None:
        setattr(self.s.layers, name, bool(value))
        if self.s.rec is not None:
            self.s.redraw()

    def _opacity(self, value: float) -> None:
        op = self.s.layers.opacity
        op["auto"] = op["ground_truth"] = value
        op["edited"] = min(1.0, value + 0.1)
        if self.s.rec is not None:
            self.s.redraw()

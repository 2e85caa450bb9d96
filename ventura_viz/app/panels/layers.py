"""Layers: what the canvas shows (keys 1-6), the mask opacity, and the view."""

from __future__ import annotations

from ventura_viz.app.panels import Panel

LAYER_LABELS = {"tracks": "Breadcrumbs (1)", "auto_mask": "Auto mask (2)",
                "edited_mask": "Edited / propagated mask (3)",
                "ground_truth": "Ground-truth mask (4)", "waypoints": "Waypoints (5)",
                "plan": "Planner output (6)"}


class LayersPanel(Panel):
    def __init__(self, session, gui):
        super().__init__(session, gui)
        L = session.layers
        with gui.add_folder("Layers"):
            self.boxes = {name: gui.add_checkbox(label, getattr(L, name))
                          for name, label in LAYER_LABELS.items()}
            self.boxes["tracks"].hint = "coloured by drop time: blue early, red late"
            self.opacity = gui.add_slider("Mask opacity", 0.0, 1.0, 0.05, L.opacity["auto"])
            self.flat = gui.add_checkbox("Keep the view flat", True,
                                         hint="undo any tilt of the view at once (labelling "
                                              "happens on the image plane)")
            self.reset = gui.add_button("Fit view (Home)", icon="focus-centered")
        for name, box in self.boxes.items():
            box.on_update(lambda e, n=name: self._set(n, e.target.value))
        self.opacity.on_update(lambda e: self._opacity(e.target.value))
        self.flat.on_update(lambda e: self._flat(e.target.value))
        self.reset.on_click(lambda _: session.reset_view())

    def toggle(self, name: str) -> None:
        """Flip a layer (a hotkey); the checkbox follows."""
        self.boxes[name].value = not getattr(self.s.layers, name)
        self._set(name, self.boxes[name].value)

    def _set(self, name: str, value: bool) -> None:
        if getattr(self.s.layers, name) == bool(value):
            return
        setattr(self.s.layers, name, bool(value))
        if self.s.rec is not None:
            self.s.redraw()

    def _flat(self, value: bool) -> None:
        self.s.canvas.flat = bool(value)
        if value:
            self.s.canvas.keep_flat()

    def _opacity(self, value: float) -> None:
        op = self.s.layers.opacity
        op["auto"] = op["ground_truth"] = value
        op["edited"] = min(1.0, value + 0.1)
        op["propagated"] = min(1.0, value + 0.05)
        if self.s.rec is not None:
            self.s.redraw()
